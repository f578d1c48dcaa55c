"""
Issue 21.4 over ROS, on simulated time: record the live pipeline, identify, observe again.

The plant node runs a beam that differs from the config (``plant.beam.*``:
EI +3 %, rho -2 %, m -8 %, kappa +6 %, ``plant.damping_ratio`` 0.002) under a
chirp; its ``inputs`` and ``outputs`` are recorded from the topics, paired
as ``identify`` pairs a bag's (`held_inputs`) and identified; then the
pipeline runs again under a sine, once with the config's values and once
with the file that ``identify`` writes (`write_parameter_file`) given to every
node as ``--ros-args --params-file calibrated.yaml``, as ``ros2 run`` takes it:
the monitor's floor of ``error_norm_sq`` falls by orders of magnitude.
"""

from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.recorded.signals import held_inputs, Signal
from beam_observer.ros.messages import stamp_to_ns
from beam_observer.ros.params import sample_qos
from beam_observer.studies import identify as ident
from beam_observer.studies.spillover import floor
from beam_observer.testing import Pipeline
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

NS = 1_000_000_000
TRUTH = {'plant.beam.bending_stiffness': 36.46 * 1.03, 'plant.beam.linear_density': 0.675 * 0.98,
         'plant.beam.body_mass': 0.5 * 0.92, 'plant.beam.spring_stiffness': 100.0 * 1.06,
         'plant.damping_ratio': 0.002}
BASE = {'output_model': 'physical', 'modes': 16, 'observer.method': 'sampled',
        'observer.gains': [100.0] * 5, 'qos.samples': 'reliable',
        'plant.real_time_factor': 50.0, **TRUTH}


def _signal(messages, topic):
    stamps = np.array([s for s, _, _ in messages], dtype=np.int64)
    values = np.array([v for _, _, v in messages], float)
    return Signal(stamps, values, tuple(messages[0][1]), topic)


def _record(ros_context, seconds):
    overrides = {**BASE, 'plant.input.kind': 'chirp', 'plant.input.frequency': 2.0,
                 'plant.input.frequency_end': 120.0, 'plant.input.duration': 5.0}
    with Pipeline(ros_context, overrides, namespace='ident', nodes=('plant',)) as pipe:
        qos = sample_qos(pipe.plant.settings)
        out = pipe.record('outputs', JointState, qos, lambda m: (
            stamp_to_ns(m.header.stamp), tuple(m.name), tuple(m.position)))
        inp = pipe.record('inputs', JointState, sample_qos(pipe.plant.settings, 'qos.inputs'),
                          lambda m: (stamp_to_ns(m.header.stamp), tuple(m.name),
                                     tuple(m.effort)))
        t0 = pipe.plant.t0_ns
        assert pipe.spin_until(lambda: len(out) > 0 and out[-1][0] - t0 >= seconds * NS, 300)
        pipe.spin_until(lambda: False, 0.2)
    outputs = _signal(out.messages, 'outputs')
    inputs = _signal(inp.messages, 'inputs')
    keep, u = held_inputs(outputs, inputs)
    t = (outputs.stamps[keep] - outputs.stamps[keep[0]]) / NS
    return ident.Record(t, u, outputs.values[keep], inputs.names, outputs.names, 'pipeline')


def _floor(ros_context, seconds, params_files=()):
    overrides = {**BASE, 'plant.input.kind': 'sine', 'plant.input.frequency': 2.0}
    with Pipeline(ros_context, overrides, namespace='floor',
                  params_files=params_files) as pipe:
        e2 = pipe.record('error_norm_sq', Float64, transform=lambda m: m.data)
        mon = pipe.monitor
        assert pipe.spin_until(lambda: mon.last_stamp is not None
                               and mon.last_stamp >= seconds * NS, 300)
    assert len(e2) > 400 * seconds, len(e2)             # the monitor: every 2nd sample
    return floor(e2.messages)


@pytest.mark.slow
def test_identify_from_the_live_pipeline_lowers_the_monitors_floor(ros_context, tmp_path):
    record = _record(ros_context, 6.0)
    values = dict(Settings({'output_model': 'physical'}).values)
    rec = ident.check_record(record, values, rate=1000.0)     # no gaps: every sample arrived
    res = ident.identify(rec, values)
    truth = {k.replace('plant.beam.', 'beam.').replace('plant.', 'beam.'): v
             for k, v in TRUTH.items()}
    for name, value in zip(res.names, res.value):
        tol = 1e-3 if name == 'beam.damping_ratio' else 1e-4
        assert abs(value / truth[name] - 1) < tol, (name, value, truth[name])
    print('identified:', {n: f'{v / truth[n] - 1:+.2e}' for n, v in zip(res.names, res.value)},
          f'{res.seconds:.0f} s')
    calibrated = tmp_path / 'calibrated.yaml'
    ident.write_parameter_file(str(calibrated), res, rec)
    assert load_parameter_file(str(calibrated)) == res.values()
    before = _floor(ros_context, 6.0)
    after = _floor(ros_context, 6.0, [str(calibrated)])
    print(f'monitor floor: config {before:.3e}, calibrated {after:.3e}')
    assert after < 1e-4 * before, (before, after)
