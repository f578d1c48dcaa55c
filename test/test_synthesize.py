"""
``beam-observer synthesize``: the plant of a parameter file, offline, into a bag (issue 21.1).

The bag is read back with rosbags' own reader and CDR deserialiser (not the
package's codec), its true state checked against the exact flow of ``A``
from scipy's ``expm`` (not the package's flow), the finite-element plant
against the modal one (two independent discretisations of one beam), the
noise against its seed, and the bag against ``replay``.
"""

import os

from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.errors import ParameterError
from beam_observer.core.plant import InputSignal
from beam_observer.core.projection import paper_start, Projection
from beam_observer.recorded.codec import typestore
from beam_observer.recorded.replay import replay
from beam_observer.recorded.synthesize import PlantRun, synthesize
import numpy as np
import pytest
from scipy.linalg import expm
import yaml

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config', 'beam.yaml')
BASE = load_parameter_file(CONFIG)
NS = 1_000_000_000
CHIRP = {'plant.input.kind': 'chirp', 'plant.input.amplitude': 2.0,
         'plant.input.frequency': 2.0, 'plant.input.frequency_end': 60.0,
         'plant.input.duration': 1.0}


def settings(**values):
    return Settings({**BASE, 'modes': 8, 'plant.modes': 8, **CHIRP, **values})


def read_bag(path):
    """``{topic: (stamps, receive, position, velocity, effort, names, frame)}`` via rosbags."""
    from rosbags.rosbag2 import Reader
    ts = typestore()
    out = {}
    with Reader(path) as reader:
        rows = {}
        for conn, receive, raw in reader.messages():
            assert conn.msgtype == 'sensor_msgs/msg/JointState'
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            rows.setdefault(conn.topic, []).append((msg, receive))
    for topic, items in rows.items():
        msgs = [m for m, _ in items]
        out[topic] = {
            'stamps': np.array([m.header.stamp.sec * NS + m.header.stamp.nanosec for m in msgs]),
            'receive': np.array([r for _, r in items]),
            'position': np.array([m.position for m in msgs]),
            'velocity': np.array([m.velocity for m in msgs]),
            'effort': np.array([m.effort for m in msgs]),
            'names': list(msgs[0].name), 'frame': {m.header.frame_id for m in msgs}}
    return out


def expm_plant(st, n_steps, dt):
    """Step the modal plant of `st` by scipy's expm of the Van Loan block (ZOH input)."""
    system = st.plant_system()
    a, b = system.a_matrix(), system.b_matrix()
    zeta = st['plant.damping_ratio']
    n = system.n_modes
    a[n:, n:] -= np.diag(2 * zeta * system.omega)      # eta' = ... - 2 zeta omega eta
    big = np.zeros((2 * n + b.shape[1],) * 2)
    big[:2 * n, :2 * n], big[:2 * n, 2 * n:] = a, b
    e = expm(big * dt)
    phi, gam = e[:2 * n, :2 * n], e[:2 * n, 2 * n:]
    sig = st.input_signal()
    z = paper_start(system.omega, n)
    states, inputs = [], []
    for k in range(n_steps):
        u = np.zeros(b.shape[1])
        u[sig.channel] = sig(k * dt)
        states.append(z)
        inputs.append(u)
        z = phi @ z + gam @ u
    return np.array(states), np.array(inputs), system


def test_the_bag_holds_the_plant_as_record_writes_it(tmp_path):
    st = settings(**{'plant.damping_ratio': 0.01, 'plant.beam.body_mass': 0.46})
    res = synthesize(st, 0.5, str(tmp_path / 'bag'))
    assert res.samples == 500 and res.saturated == 0 and res.topics == {
        '/beam/inputs': 500, '/beam/outputs': 500, '/beam/true_state': 500}
    bag = read_bag(str(tmp_path / 'bag'))
    assert sorted(bag) == ['/beam/inputs', '/beam/outputs', '/beam/true_state']
    z, u, system = expm_plant(st, 500, 1e-3)
    for topic in bag.values():
        # stamped in plant time t_k = k h from 0, received at the stamp, no frame id
        assert np.array_equal(topic['stamps'], np.arange(500) * 1_000_000)
        assert np.array_equal(topic['receive'], topic['stamps'])
        assert topic['frame'] == {''}
    inputs, outputs, true = bag['/beam/inputs'], bag['/beam/outputs'], bag['/beam/true_state']
    assert inputs['names'] == list(system.input_names)
    assert outputs['names'] == list(system.output_names)
    assert true['names'] == [f'mode_{j}' for j in range(1, 9)]
    # the input in effort, the output in position, xi in position and eta in velocity
    assert inputs['position'].size == inputs['velocity'].size == 0
    assert np.array_equal(inputs['effort'], u)
    got = np.hstack([true['position'], true['velocity']])
    # plant.beam.body_mass: the plant is not the observer's beam, so true_state is the
    # plant's state projected on the observer's modes (core.projection), not its own modes
    want = np.array([Projection(st.system().spectrum, system)(zk) for zk in z])
    assert np.max(np.abs(got - want)) < 1e-10 * np.max(np.abs(want))
    assert not np.allclose(got, z, rtol=1e-3)
    assert np.max(np.abs(outputs['position'] - z[:, :8] @ system.c1.T)) \
        < 1e-10 * np.max(np.abs(outputs['position']))
    # QoS: what record offers for the node's publishers (outputs best effort by default)
    with open(tmp_path / 'bag' / 'metadata.yaml') as fh:
        info = yaml.safe_load(fh)['rosbag2_bagfile_information']
    assert info['version'] == 8 and info['storage_identifier'] == 'mcap'
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
           for t in info['topics_with_message_count']}
    assert 'reliability: 1' in qos['/beam/inputs'] and 'reliability: 2' in qos['/beam/outputs']


def test_the_matched_true_state_is_the_exact_flow_of_a(tmp_path):
    """plant.modes = modes, the observer's beam: true_state is the plant's own state."""
    st = settings(**{'plant.damping_ratio': 0.002})
    synthesize(st, 1.0, str(tmp_path / 'bag'))
    true = read_bag(str(tmp_path / 'bag'))['/beam/true_state']
    z, _, _ = expm_plant(st, 1000, 1e-3)
    got = np.hstack([true['position'], true['velocity']])
    assert np.max(np.abs(got - z)) < 1e-12 * np.max(np.abs(z))


def test_the_fem_plant_agrees_with_the_modal_plant(tmp_path):
    """Two discretisations of one beam (EI +3 %, damped): the low modes agree."""
    values = {'output_model': 'physical', 'plant.modes': 40, 'plant.fem.elements': 60,
              'plant.damping_ratio': 0.002, 'plant.beam.bending_stiffness': 36.46 * 1.03}
    runs = {}
    for model in ('fem', 'modal'):
        synthesize(settings(**values, **{'plant.model': model}), 1.0, str(tmp_path / model))
        runs[model] = read_bag(str(tmp_path / model))
    fem, modal = runs['fem']['/beam/true_state'], runs['modal']['/beam/true_state']
    assert fem['names'] == modal['names'] and len(fem['names']) == 40
    for j in range(4):          # the finite-element error of mode j grows with j (1e-4 at 4)
        scale = np.max(np.abs(modal['position'][:, j]))
        assert np.max(np.abs(fem['position'][:, j] - modal['position'][:, j])) < 2e-4 * scale
    y_fem, y_modal = runs['fem']['/beam/outputs']['position'], \
        runs['modal']['/beam/outputs']['position']
    assert np.all(np.max(np.abs(y_fem - y_modal), axis=0)
                  < 5e-3 * np.max(np.abs(y_modal), axis=0))
    assert np.array_equal(runs['fem']['/beam/inputs']['effort'],
                          runs['modal']['/beam/inputs']['effort'])


def test_noise_is_deterministic_by_seed(tmp_path):
    sigma = [1e-4, 2e-5, 2e-5, 2e-5, 2e-5]
    st = settings(**{'output_model': 'physical', 'plant.noise.sigma': sigma,
                     'plant.noise.seed': 7})
    synthesize(st, 0.5, str(tmp_path / 'a' / 'bag'))
    synthesize(st, 0.5, str(tmp_path / 'b' / 'bag'), seed=7)
    synthesize(st, 0.5, str(tmp_path / 'c' / 'bag'), seed=8)
    synthesize(settings(output_model='physical'), 0.5, str(tmp_path / 'clean' / 'bag'))
    a, b, c, clean = (read_bag(str(tmp_path / x / 'bag')) for x in ('a', 'b', 'c', 'clean'))
    for topic in a:
        for key in ('position', 'velocity', 'effort'):
            assert np.array_equal(a[topic][key], b[topic][key])     # same seed: same bits
    for name in ('bag.mcap', 'metadata.yaml'):        # the files too, byte for byte
        assert (tmp_path / 'a' / 'bag' / name).read_bytes() \
            == (tmp_path / 'b' / 'bag' / name).read_bytes()
    y = {k: v['/beam/outputs']['position'] for k, v in (('a', a), ('c', c), ('clean', clean))}
    assert not np.allclose(y['a'], y['c'])
    assert np.array_equal(a['/beam/true_state']['position'], c['/beam/true_state']['position'])
    for noisy in (y['a'], y['c']):
        err = noisy - y['clean']
        assert np.allclose(err.std(axis=0), sigma, rtol=0.15)     # 500 samples: ~3 % spread
        assert np.allclose(err.mean(axis=0), 0, atol=0.2 * np.array(sigma))


def test_the_bag_replays(tmp_path):
    """Replay reads the bag like a recorded one: every sample; the matched observer converges."""
    st = settings(**{'observer.gains': [6.0] * 5})
    synthesize(st, 2.0, str(tmp_path / 'bag'))
    res = replay(str(tmp_path / 'bag'), st)
    assert res.outputs == res.inputs == res.truths == len(res.stamps) == 2000
    assert not res.rejected and res.counters['input_gaps'] == 0
    assert res.measures[-1][0] < 1e-4 * res.measures[0][0]      # 3e-6 in 2 s


def test_plant_keys_reach_the_bag(tmp_path):
    """plant.rate, plant.input.* and plant.initial_condition (the plant's time: k h, h in s)."""
    st = settings(**{'plant.rate': 500.0, 'plant.input.kind': 'sine',
                     'plant.input.channel': 1, 'plant.input.amplitude': 0.3,
                     'plant.input.frequency': 7.0, 'plant.initial_condition': 'zero'})
    synthesize(st, 0.2, str(tmp_path / 'bag'))
    bag = read_bag(str(tmp_path / 'bag'))
    stamps = bag['/beam/inputs']['stamps']
    assert np.array_equal(stamps, np.arange(100) * 2_000_000)
    sig = InputSignal('sine', 1, 0.3, 7.0)
    want = np.zeros((100, 3))
    want[:, 1] = [sig(k * (2_000_000 / NS)) for k in range(100)]
    assert np.array_equal(bag['/beam/inputs']['effort'], want)
    true = bag['/beam/true_state']
    assert not np.any(true['position'][0]) and not np.any(true['velocity'][0])   # zero start
    assert np.any(true['position'][-1])                                         # driven


def test_refusals_name_the_flag_and_write_nothing(tmp_path, capsys):
    cfg = tmp_path / 'beam.yaml'
    cfg.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'plant': {'damping_ratio': 1.5}}}}))
    cases = [(['--t-end', '0'], '--t-end'), (['--t-end', 'nan'], '--t-end'),
             (['--t-end', '1e9'], '--t-end'), (['--t-end', '1', '--seed', '-1'], '--seed'),
             (['--t-end', '1', '--config', str(cfg)], 'plant.damping_ratio')]
    for argv, name in cases:
        out = tmp_path / 'never'
        assert main(['synthesize', '-o', str(out), '--quiet'] + argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and name in err[0] and 'Traceback' not in err[0], err
        assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ['beam.yaml']
    with pytest.raises(ParameterError, match='--seed'):
        PlantRun(settings(), 1.0, seed=2 ** 32)


def test_the_command_writes_and_refuses_to_overwrite(tmp_path, capsys):
    out = str(tmp_path / 'bag')
    assert main(['synthesize', '--t-end', '0.05', '-o', out, '--seed', '3', '--quiet']) == 0
    line = capsys.readouterr().out
    assert 'wrote' in line and '50 samples' in line
    assert sorted(os.listdir(out)) == ['bag.mcap', 'metadata.yaml']
    assert main(['synthesize', '--t-end', '0.05', '-o', out, '--quiet']) == 2
    assert 'exists already' in capsys.readouterr().err


def test_the_drive_clips_generator_plus_command_to_the_limits():
    """The drive of synthesize and simulate --plant saturates as the plant node, per input."""
    from beam_observer.core.plant import PlantDrive
    sig = InputSignal('step', 0, 40.0)
    drive = PlantDrive([sig], 3, [44.5, 0.34, 0.34])
    assert np.array_equal(drive(1.0), [40.0, 0.0, 0.0]) and drive.saturated == 0
    assert np.array_equal(drive(1.0, np.array([10.0, -1.0, 0.2])), [44.5, -0.34, 0.2])
    assert drive.saturated == 1
    assert np.array_equal(PlantDrive([sig], 3)(1.0, np.array([1e15, 0, 0])), [1e15 + 40, 0, 0])
