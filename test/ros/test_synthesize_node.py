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
    from bag_helpers import assert_played_bag_gives_the_replay
    from beam_observer.recorded.synthesize import synthesize
    values = {'modes': 8, 'plant.modes': 8, 'observer.gains': [6.0] * 5}
    st = Settings(values)
    path = str(tmp_path / 'synth')
    synthesize(st, 1.0, path)
    with Pipeline(ros_context, values, namespace='beam', nodes=('observer',)) as pipe:
        # /clock comes at 40 Hz, and a loaded machine batches even those (11 .. 214
        # estimates seen at load 7-9)
        assert_played_bag_gives_the_replay(pipe, ros_context, path, st, 5)
