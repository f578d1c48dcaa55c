"""Record from a live pipeline, replay it offline (determinism); play a bag into ROS."""

import threading

from bag_helpers import assert_rosbag2_mcap_readable, plant_samples, write_plant_bag
from beam_observer.recorded import codec
from beam_observer.recorded import reader as rd
from beam_observer.recorded import replay as rp
from beam_observer.ros import bag
from beam_observer.ros.messages import joint_state
from beam_observer.testing import Pipeline, spin_until
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

TOPICS = {'outputs': codec.JOINT_STATE, 'inputs': codec.JOINT_STATE,
          'true_state': codec.JOINT_STATE, 'estimate': codec.JOINT_STATE}


def test_record_then_replay_gives_the_estimates_the_node_published(ros_context, tmp_path):
    """Same method and gains: the replay reproduces every published estimate, same stamps."""
    path = str(tmp_path / 'live')
    overrides = {'modes': 16, 'observer.method': 'sampled', 'observer.gains': [6.0] * 5,
                 'qos.samples': 'reliable'}       # a lossless recording (see docs/replay.md)
    with Pipeline(ros_context, overrides, nodes=('plant', 'observer')) as pipe:
        # three bad outputs among the good ones: the node and the replay must count the same
        bad = pipe.probe.create_publisher(
            JointState, 'outputs', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        loops = {'n': 0}

        def inject():
            loops['n'] += 1
            if loops['n'] in (20, 30, 40):
                now = pipe.observer.get_clock().now().nanoseconds
                names = ['wrong'] + list(pipe.observer.output_names[1:])
                bad.publish(joint_state(now, names, np.zeros(len(names))))
            return False

        counts = bag.record(path, TOPICS, '/beam', duration=4.0, context=ros_context,
                            executor=pipe.executor, use_sim_time=True, log=lambda _: None,
                            stop=inject)
        obs = pipe.observer
        node_rejected = dict(obs.rejected)
        node_counters = {'rejected': sum(obs.rejected.values()),
                         'input_gaps': obs.estimator.input_gaps,
                         'dropped': sum(obs.estimator.dropped.values()),
                         'processed': obs.estimator.processed}
        settings = obs.settings
        hashes = {str(i.topic_type_hash) for i in
                  pipe.probe.get_publishers_info_by_topic('/beam/outputs')}
    assert counts['/beam/outputs'] > 500 and counts['/beam/estimate'] > 300, counts
    # the recorded type hash is the one the publishers announce
    with rd.open_bag(path) as reader:
        digest = {c.topic: c.digest for c in reader.connections}
        est_conn = [c for c in reader.connections if c.topic == '/beam/estimate']
        published = [codec.decode_joint_state(raw) for _, _, raw in
                     reader.messages(connections=est_conn)]
    assert hashes == {digest['/beam/outputs']}, (digest, hashes)
    assert_rosbag2_mcap_readable(path)      # what rosbag2_storage_mcap reads (bag_helpers)
    res = rp.replay(path, settings)
    by_stamp = dict(zip(res.stamps, res.states))
    corrected = [m for m in published if m.frame_id == 'corrected']
    assert len(corrected) > 300
    n = settings['modes']
    worst, missing = 0.0, 0
    for m in corrected:
        state = by_stamp.get(m.stamp_ns)
        if state is None:
            missing += 1
            continue
        ref = np.concatenate([m.position, m.velocity])
        worst = max(worst, float(np.max(np.abs(state - ref)) / np.max(np.abs(ref))))
    print(f'node counters {node_counters}; replay {rp.rejection_line(res)}; '
          f'{len(corrected)} published estimates compared, worst relative difference '
          f'{worst:.3g}, {missing} at stamps the replay has not')
    assert len(state) == 2 * n
    # the node's rejection counters, reproduced from the bag
    assert node_rejected == {('outputs', 'wrong_names'): 3}
    assert res.rejected == node_rejected
    if node_counters['input_gaps'] == node_counters['dropped'] == 0:
        assert missing == 0 and worst < 1e-12, (missing, worst)
    # error measures wherever true_state of the same stamp was recorded (the recording may
    # stop between an output and its true_state)
    measured = [m for m in res.measures if m is not None]
    assert len(measured) >= len(res.measures) - 2
    assert measured[-1][0] < measured[0][0]


def test_play_publishes_the_stamps_and_clock(ros_context, tmp_path):
    from beam_observer.config.settings import load_parameter_file, Settings
    import os
    config = os.path.join(os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..')),
                          'config', 'beam.yaml')
    st = Settings({**load_parameter_file(config), 'modes': 6})
    path = write_plant_bag(str(tmp_path / 'p'), st, 0.3)
    stamps = [t for t, *_ in plant_samples(st, 0.3)]
    node = rclpy.create_node('play_probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    got, clocks = [], []
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, '/beam/outputs',
                             lambda m: got.append(m.header.stamp.sec * 10**9
                                                  + m.header.stamp.nanosec), qos)
    node.create_subscription(Clock, '/clock', lambda m: clocks.append(
        m.clock.sec * 10**9 + m.clock.nanosec), 100)
    sent = []
    thread = threading.Thread(target=lambda: sent.append(bag.play(
        path, rate=2.0, clock=True, context=ros_context, log=lambda _: None, start_wait=1.0)))
    thread.start()
    try:
        spin_until(executor, lambda: len(got) >= len(stamps) and not thread.is_alive()
                   and clocks and clocks[-1] >= stamps[-1], 20)
    finally:
        thread.join(20)
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
    assert sent == [3 * len(stamps)]
    assert got == stamps
    assert clocks and clocks == sorted(clocks)
    # /clock runs on the bag's (receive) time: from the first to the last message
    assert stamps[0] <= clocks[0] and clocks[-1] >= stamps[-1]


def test_a_played_bag_drives_the_observer_node_to_the_replayed_estimates(ros_context,
                                                                         tmp_path):
    """``play --clock`` into the live observer (sim time): what it publishes is the replay's."""
    from beam_observer.config.settings import load_parameter_file, Settings
    import os
    config = os.path.join(os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..')),
                          'config', 'beam.yaml')
    st = Settings({**load_parameter_file(config), 'modes': 8, 'observer.gains': [6.0] * 5})
    path = write_plant_bag(str(tmp_path / 'p'), st, 1.0)
    with Pipeline(ros_context, {'modes': 8, 'observer.gains': [6.0] * 5},
                  nodes=('observer',)) as pipe:
        published = pipe.record('estimate', JointState, transform=lambda m: (
            m.header.frame_id, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
            np.concatenate([m.position, m.velocity])))
        thread = threading.Thread(target=lambda: bag.play(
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
    # one estimate per timer tick that folded samples in: fewer than the samples when the
    # executor takes several /clock messages before a tick (a loaded machine)
    assert len(corrected) > 100, (len(published), counters)
    assert counters == ({}, 0)
    assert all(t in by_stamp for t, _ in corrected)
    worst = max(float(np.max(np.abs(z - by_stamp[t])) / np.max(np.abs(z))) for t, z in corrected)
    assert worst < 1e-12, worst
