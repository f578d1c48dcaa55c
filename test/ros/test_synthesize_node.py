"""``synthesize`` runs the plant node's simulation: the same samples, bit for bit (issue 21.1)."""

from beam_observer.config.settings import Settings
from beam_observer.recorded.synthesize import PlantRun
from beam_observer.testing import Pipeline
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

NS = 1_000_000_000
# a plant that differs from the observer's model in every way a file can say
VALUES = {'modes': 6, 'plant.modes': 12, 'plant.damping_ratio': 0.01,
          'plant.beam.body_mass': 0.46, 'plant.noise.sigma': [1e-3] + [2e-4] * 4,
          'plant.noise.seed': 5, 'plant.input.kind': 'chirp', 'plant.input.amplitude': 3.0,
          'plant.input.frequency': 1.0, 'plant.input.frequency_end': 40.0,
          'plant.input.duration': 0.2}


def _stamped(*fields):
    return lambda m: (m.header.stamp.sec * NS + m.header.stamp.nanosec,
                      *(np.array(getattr(m, f)) for f in fields))


def test_synthesize_is_the_plant_node_sample_for_sample(ros_context):
    """Outputs (noise included), inputs and true_state of the node are PlantRun's samples."""
    values = dict(VALUES)
    qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT)
    with Pipeline(ros_context, values, namespace='synth', nodes=('plant',),
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        outputs = pipe.record('outputs', JointState, qos, _stamped('position'))
        inputs = pipe.record('inputs', JointState, qos, _stamped('effort'))
        true = pipe.record('true_state', JointState, qos, _stamped('position', 'velocity'))
        assert pipe.spin_until(lambda: pipe.plant.plant.time >= 0.5 and len(true) > 200, 120)
        t0, dt_ns = pipe.plant.t0_ns, pipe.plant.dt_ns
    run = PlantRun(Settings(values), 0.6)
    assert run.dt_ns == dt_ns
    blocks = list(run.blocks())
    ref = {name: np.vstack([getattr(b, name) for b in blocks])
           for name in ('u', 'y', 'xi', 'eta')}
    compared = 0
    for rec, names in ((outputs, ('y',)), (inputs, ('u',)), (true, ('xi', 'eta'))):
        assert len(rec) > 200
        for stamp, *arrays in rec.messages:
            k = (stamp - t0) // dt_ns
            assert (stamp - t0) % dt_ns == 0
            if k >= run.samples:
                continue
            for name, got in zip(names, arrays):
                assert np.array_equal(got, ref[name][k]), (name, k)
            compared += 1
    assert compared > 600


def test_a_synthesized_bag_plays_into_the_observer_node(ros_context, tmp_path):
    """``play --clock`` of a synthesized bag (stamps from t = 0): the node estimates as replay."""
    import threading

    from beam_observer.recorded import replay as rp
    from beam_observer.recorded.synthesize import synthesize
    from beam_observer.ros.record_play import play
    values = {'modes': 8, 'plant.modes': 8, 'observer.gains': [6.0] * 5}
    st = Settings(values)
    path = str(tmp_path / 'synth')
    synthesize(st, 1.0, path)
    with Pipeline(ros_context, values, namespace='beam', nodes=('observer',)) as pipe:
        published = pipe.record('estimate', JointState, transform=lambda m: (
            m.header.frame_id, m.header.stamp.sec * NS + m.header.stamp.nanosec,
            np.concatenate([m.position, m.velocity])))
        thread = threading.Thread(target=lambda: play(
            path, clock=True, context=ros_context, log=lambda _: None, start_wait=1.0))
        thread.start()
        try:
            pipe.spin_until(lambda: not thread.is_alive(), 30)
            pipe.spin_until(lambda: False, 0.5)
        finally:
            thread.join(30)
        counters = (dict(pipe.observer.rejected), pipe.observer.estimator.input_gaps)
    res = rp.replay(path, st)
    by_stamp = dict(zip(res.stamps, res.states))
    corrected = [(t, z) for f, t, z in published.messages if f == 'corrected']
    # one estimate per timer tick that folded samples in: /clock comes at 40 Hz, and a
    # loaded machine batches even those (11 .. 214 estimates seen at load 7-9)
    assert len(corrected) > 5, (len(published), counters)
    assert counters == ({}, 0)
    assert all(t in by_stamp for t, _ in corrected)
    worst = max(float(np.max(np.abs(z - by_stamp[t])) / np.max(np.abs(z))) for t, z in corrected)
    assert worst < 1e-12, worst
