"""
Issue 12 in the pipeline: the plant node's richer plant, the monitor's three measures.

The floors the pipeline reaches are checked against the offline study
(`beam_observer.studies.spillover.simulate_spillover`, what ``beam-observer
simulate --plant-modes`` runs), the finite-element plant's ``true_state``
against its own field, and the impossible plants against their refusals (at
start, exit 2 with one line; through the parameter service).
"""

import subprocess

from beam_observer.config.settings import Settings
from beam_observer.core.observer import Observer
from beam_observer.core.plant import input_vector
from beam_observer.core.projection import build_plant
from beam_observer.ros.messages import stamp_to_ns
from beam_observer.ros.params import sample_qos
from beam_observer.studies.spillover import floor, simulate_spillover
from beam_observer.testing import parameters, Pipeline, venv_executable
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

NS = 1_000_000_000
T_END = 6.0          # s of sample time: the floor is reached by about 4 s (N = 16, gamma = 6)


def test_spillover_floor_matches_the_offline_study(ros_context):
    """Default plant (100 modes), N = 16, gamma = 6, sampled, 2 Hz sine: floors within 2x."""
    overrides = {'modes': 16, 'observer.method': 'sampled'}     # plant.modes: 100 (default)
    with Pipeline(ros_context, overrides, namespace='floor',
                  plant={'plant.real_time_factor': 50.0}) as pipe:
        assert pipe.plant.system.n_modes == 100 and len(pipe.plant.mode_names) == 100
        stamps = pipe.record('error', JointState, transform=lambda m: stamp_to_ns(m.header.stamp))
        rec = {name: pipe.record(name, Float64, transform=lambda m: m.data)
               for name in ('error_norm_sq', 'state_error_sq', 'deflection_error')}
        mon = pipe.monitor
        assert pipe.spin_until(lambda: mon.last_stamp is not None
                               and mon.last_stamp >= T_END * NS, 240), pipe.plant.step_index
        pipe.spin_until(lambda: False, 0.2)
        statuses = {s.name.rsplit(': ', 1)[-1]: s for s in mon.diagnostic_statuses()}
        t0 = pipe.plant.t0_ns
    n = min(len(stamps), *(len(r) for r in rec.values()))
    assert n > 2000, n
    # the k-th message of each topic is of the k-th match (reliable, one executor)
    t = (np.array(stamps.messages[:n]) - t0) / NS
    keep = t <= T_END
    got = {name: np.array(r.messages[:n])[keep] for name, r in rec.items()}
    assert np.all(got['state_error_sq'] >= got['error_norm_sq'])
    assert got['state_error_sq'][-1] > got['error_norm_sq'][-1]     # the tail beyond N counts
    pipeline = {name: floor(v) for name, v in got.items()}
    # the offline study: the same beam, N, gamma, input, step and sample time
    st = Settings(overrides)
    setup = build_plant(st, 1e-3)
    system = setup.observer_system.truncated(16)
    obs = Observer(system, st.gains, 1e-3, 'sampled')
    _, e2, s2, dw = simulate_spillover(setup, obs, int(round(T_END * 1e3)), [st.input_signal()])
    offline = {'error_norm_sq': floor(e2), 'state_error_sq': floor(s2),
               'deflection_error': floor(dw)}
    ratios = {name: pipeline[name] / offline[name] for name in offline}
    print('floors, pipeline vs offline:',
          {name: f'{pipeline[name]:.3e} / {offline[name]:.3e}' for name in offline})
    assert all(0.5 < r < 2.0 for r in ratios.values()), ratios    # measured: within 0.5 %
    # far above round-off: the spillover floor (the matched case falls to 1e-20, see
    # test_ros_pipeline.test_sampled_converges_below_1e_minus_20_in_20_s)
    assert pipeline['error_norm_sq'] > 1e-12 * e2[0]
    # /diagnostics: the last values and the share beyond mode N
    error = statuses['error']
    values = {kv.key: kv.value for kv in error.values}
    share = float(values['share_beyond_mode_n'])
    assert 0.0 < share < 1.0, values
    assert float(values['state_error_sq']) == pytest.approx(mon.last_state)
    assert float(values['deflection_error_m']) == pytest.approx(mon.last_deflection)
    assert values['truth_modes'] == '100' and values['observer_modes'] == '16'
    assert 'beyond mode 16' in error.message, error.message


def test_fem_plant_true_state_reproduces_its_field_between_grid_points(ros_context):
    """plant.model fem: the published true_state, on the observer's modes, gives w(x) of the FE."""
    overrides = {'modes': 16, 'output_model': 'physical', 'plant.model': 'fem',
                 'plant.modes': 60, 'plant.fem.elements': 100}
    with Pipeline(ros_context, overrides, nodes=('plant',), namespace='fem',
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        plant = pipe.plant
        assert plant.system.beam.n_elements == 100 and not plant.projection.matched
        states = pipe.record('true_state', JointState, sample_qos(plant.settings))
        assert pipe.spin_until(lambda: len(states) > 0
                               and stamp_to_ns(states[-1].header.stamp) - plant.t0_ns
                               >= 300 * plant.dt_ns, 60)
        msg = states[-1]
        k = (stamp_to_ns(msg.header.stamp) - plant.t0_ns) // plant.dt_ns
    assert list(msg.name) == [f'mode_{j + 1}' for j in range(60)]
    # an offline FE plant driven by the same generator to the same sample
    st = Settings(overrides)
    setup = build_plant(st, 1e-3)
    fem = setup.plant
    signals = [st.input_signal()]
    for _ in range(k):
        fem.step(input_vector(signals, 3, fem.time))
    xi, eta = np.array(msg.position), np.array(msg.velocity)
    np.testing.assert_allclose(np.concatenate([xi, eta]), setup.true_state(), rtol=0,
                               atol=1e-12 * np.abs(setup.true_state()).max())
    # between the grid points: the FE field itself against the observer's modes
    x = np.linspace(0.013, 1.87, 97)
    z, m = fem.state, fem.system.n_modes
    values = fem.system.mode_values(x)
    w_fem = (z[:m] / fem.system.omega) @ values
    shapes = setup.observer_system.spectrum.shapes(x)
    w_obs = (xi / setup.observer_system.omega) @ shapes
    err = np.abs(w_obs - w_fem).max() / np.abs(w_fem).max()
    print(f'fem plant at t = {k} ms: max |w_true_state - w_fem| / max |w_fem| = {err:.2e}')
    assert err < 1e-5


@pytest.mark.parametrize('args, name', [
    (['-p', 'plant.modes:=10'], 'plant.modes'),
    (['-p', 'plant.model:=fem'], 'plant.model'),
    (['-p', 'plant.beam.sensor_positions:=[0.075, 0.716, 1.128, 2.0]'],
     'plant.beam.sensor_positions'),
])
def test_impossible_plants_exit_2_with_one_line(ros_environment, args, name):
    proc = subprocess.run([venv_executable('plant_node'), '--ros-args', *args],
                          capture_output=True, text=True, timeout=60)
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err)
    assert err.startswith(f'plant_node: error: {name} ') and '\n' not in err, err


def test_impossible_plants_are_refused_through_the_parameter_service(ros_context):
    with Pipeline(ros_context, {'modes': 16}, nodes=('plant',), namespace='plantparams',
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        node = pipe.plant.get_fully_qualified_name()
        client = pipe.probe.create_client(SetParameters, f'{node}/set_parameters')
        assert pipe.spin_until(client.service_is_ready, 10)

        def set_(values):
            fut = client.call_async(SetParameters.Request(parameters=[
                p.to_parameter_msg() for p in parameters(values)]))
            assert pipe.spin_until(fut.done, 10)
            return fut.result().results[0]

        # plant.* structure is read-only in a running node (the descriptor says so), so an
        # impossible plant is refused before it is built, naming the parameter, as is a
        # possible one (restart the node with it)
        for values in ({'plant.modes': 10}, {'plant.model': 'fem'},
                       {'plant.beam.sensor_positions': [0.075, 0.716, 1.128, 2.0]},
                       {'plant.modes': 120}, {'plant.beam.bending_stiffness': 38.0}):
            r = set_(values)
            name, = values
            assert not r.successful and f'read-only parameter: {name}' in r.reason, (values,
                                                                                     r.reason)
        assert pipe.plant.settings['plant.modes'] == 100
        r = set_({'plant.input.amplitude': 0.5})       # a run-time parameter still changes
        assert r.successful, r.reason


def test_monitor_measures_agree_with_the_model_and_odd_truths_are_rejected(ros_context):
    """A truth of M = 40 modes, an estimate of N = 6: the three measures of `spillover`."""
    from beam_observer.ros.messages import joint_state
    from rclpy.serialization import serialize_message
    from beam_observer.core.projection import deflection_error, deflection_grid
    from beam_observer.core.projection import error_norm_sq, state_error_sq
    with Pipeline(ros_context, {'modes': 6, 'plant.modes': 40}, nodes=('monitor',),
                  namespace='measures') as pipe:
        mon = pipe.monitor
        rng = np.random.default_rng(3)
        truth, est = rng.standard_normal(80), rng.standard_normal(12)
        names = [f'mode_{j + 1}' for j in range(40)]
        # (the monitor takes serialized bytes)
        mon.on_true(serialize_message(joint_state(NS, names, truth[:40], truth[40:])), None)
        mon.on_estimate(serialize_message(joint_state(NS, names[:6], est[:6], est[6:])), None)
        assert mon.matches == 1
        grid = deflection_grid(Settings({'modes': 6}).system(40).spectrum)
        assert mon.last == pytest.approx(error_norm_sq(truth, est), rel=1e-12)
        assert mon.last_state == pytest.approx(state_error_sq(truth, est), rel=1e-12)
        assert mon.last_deflection == pytest.approx(deflection_error(truth, est, grid),
                                                    rel=1e-12)
        assert mon.share_beyond_n() == pytest.approx(1 - mon.last / mon.last_state)
        # a truth of fewer than N modes, or more than plant.modes: rejected, named
        for m in (5, 41):
            mon.on_true(serialize_message(joint_state(
                2 * NS, [f'mode_{j + 1}' for j in range(m)], np.zeros(m), np.zeros(m))), None)
        assert mon.rejected == {('true_state', 'wrong_names'): 2}
        assert '6 <= M <= 40 (plant.modes)' in mon.last_reject, mon.last_reject
