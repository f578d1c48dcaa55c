"""Record from a live pipeline, replay it offline (determinism); play a bag into ROS."""

import threading
import time

from bag_helpers import (assert_played_bag_gives_the_replay, assert_rosbag2_mcap_readable,
                         plant_samples, play_into, write_plant_bag)
from beam_observer.recorded import codec
from beam_observer.recorded import reader as rd
from beam_observer.recorded import replay as rp
from beam_observer.ros import record_play as bag
from beam_observer.ros.messages import joint_state, ns_to_stamp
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
        assert_played_bag_gives_the_replay(pipe, ros_context, path, st, 5)


def test_playing_a_bag_of_many_messages_per_log_time_resets_nothing(ros_context, tmp_path):
    """
    Issue 23.2: ``play --clock`` of a sim-time recording (15 messages per log time).

    The clock never steps back, so the observer on simulated time never sees
    time jump back and never resets its estimate; every /clock value is an
    integer nanosecond, the message times among them.
    """
    from beam_observer.config.settings import load_parameter_file, Settings
    import os
    config = os.path.join(os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..')),
                          'config', 'beam.yaml')
    st = Settings({**load_parameter_file(config), 'modes': 8, 'observer.gains': [6.0] * 5})
    path = write_plant_bag(str(tmp_path / 'p'), st, 1.5, recv_quantum_ns=5_000_000)
    with rd.open_bag(path) as reader:
        times = [t for _, t, _ in reader.messages()]
    assert len(times) >= 10 * len(set(times)), (len(times), len(set(times)))
    with Pipeline(ros_context, {'modes': 8, 'observer.gains': [6.0] * 5},
                  nodes=('observer',)) as pipe:
        clocks = pipe.record('/clock', Clock, transform=lambda m: m.clock.sec * 10**9
                             + m.clock.nanosec)
        published = pipe.record('estimate', JointState, transform=lambda m: m.header.frame_id)
        play_into(pipe, ros_context, path)
        resets = pipe.observer.reset_count
        values = list(clocks.messages)
    back = [(a, b) for a, b in zip(values, values[1:]) if b < a]
    assert back == [], f'/clock stepped back {len(back)} times, first {back[:1]}'
    assert values == sorted(set(values)), 'a /clock value repeated'
    assert set(times) <= set(values)
    # the observer ticked on that clock (few ticks on a loaded machine) and never reset
    assert 'corrected' in published.messages and resets == 0, (len(published.messages), resets)


def test_a_sim_time_recording_holds_what_comes_before_the_clock_and_counts_its_duration_on_it(
        ros_context, tmp_path):
    """
    Issue 23.3: nothing is stored at log time 0; ``duration`` is seconds of /clock.

    Outputs flow for a while before /clock starts at 100 s, then /clock runs
    at twice the wall clock: the bag starts at the clock's first time (the
    early messages held and written there, in order), spans the 1.0 s asked
    for on the clock, and took about 0.5 s of wall time to record.
    """
    node = rclpy.create_node('sim_source', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    out = node.create_publisher(JointState, '/rw/outputs', qos)
    clock_pub = node.create_publisher(Clock, '/clock', 10)
    t0 = 100 * 10**9
    state = {'n': 0, 'clock': None, 'wall0': None, 'first_clock_wall': None}

    def tick():
        state['n'] += 1
        out.publish(joint_state(state['n'], ['y0'], np.zeros(1)))   # stamp = sequence number
        if state['n'] == 40:          # 40 messages (0.2 s) after the first: the clock starts
            state['clock'], state['first_clock_wall'] = t0, time.monotonic()
        if state['clock'] is not None:
            state['clock'] += 10_000_000          # 10 ms of sim time per 5 ms of wall time
            clock_pub.publish(Clock(clock=ns_to_stamp(state['clock'])))
    node.create_timer(0.005, tick)
    path = str(tmp_path / 'sim')
    try:
        counts = bag.record(path, {'/rw/outputs': codec.JOINT_STATE}, duration=1.0,
                            context=ros_context, executor=executor, use_sim_time=True,
                            log=lambda _: None)
        end_wall = time.monotonic()
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
    with rd.open_bag(path) as reader:
        rows = [(t, codec.decode_joint_state(raw).stamp_ns) for _, t, raw in reader.messages()]
        start, end = reader.start_time, reader.end_time
    assert counts['/rw/outputs'] == len(rows) > 100
    times = [t for t, _ in rows]
    assert min(times) > t0 and start > t0, (start, min(times))      # never 0
    seq = [s for _, s in rows]
    assert seq == sorted(seq)                                      # held in arrival order
    held = [s for t, s in rows if t == times[0]]
    assert len(held) >= 20, len(held)                  # the ones before the first /clock
    assert held[0] < 40 and held[-1] >= 40
    # --duration on the recording's clock: 1.0 s of /clock, about 0.5 s of wall time
    assert 0.95e9 <= end - times[0] <= 1.1e9, (end - times[0])
    assert end_wall - state['first_clock_wall'] < 0.9


class _CountingSource:
    """A node publishing JointState 1, 2, 3, ... on `topic` every `period` s, spun in a thread."""

    def __init__(self, ros_context, name, topic, period):
        self.node = rclpy.create_node(name, context=ros_context)
        self.executor = SingleThreadedExecutor(context=ros_context)
        self.executor.add_node(self.node)
        pub = self.node.create_publisher(
            JointState, topic, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.sent = 0

        def tick():
            self.sent += 1
            pub.publish(joint_state(self.sent, ['y0'], np.full(1, float(self.sent))))
        self.node.create_timer(period, tick)
        self.stop = threading.Event()
        self.spinner = threading.Thread(target=lambda: [
            self.executor.spin_once(timeout_sec=0.01) for _ in iter(self.stop.is_set, True)])
        self.spinner.start()

    def close(self):
        """Stop spinning and destroy the node."""
        self.stop.set()
        self.spinner.join(10)
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()


def test_a_recorder_killed_mid_recording_leaves_a_bag_that_recover_restores(ros_context,
                                                                            tmp_path):
    """Issue 19.6, live: ``beam-observer record`` killed with SIGKILL, then ``recover``."""
    import signal
    import subprocess
    import sys
    from beam_observer.cli import main
    source = _CountingSource(ros_context, 'kill_source', '/rwk/outputs', 0.002)
    path = tmp_path / 'k1'
    mcap = path / 'k1.mcap'
    proc = subprocess.Popen([sys.executable, '-m', 'beam_observer', 'record', str(path),
                             '--topics', '/rwk/outputs'], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith('recording 1 topics to')
        assert path.is_dir() and mcap.is_file()          # there from the start
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and mcap.stat().st_size < 30_000:
            time.sleep(0.1)                              # chunks on the disk (1 s each)
        on_disk = mcap.stat().st_size
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        source.close()
    assert on_disk >= 30_000 and not (path / 'metadata.yaml').exists()
    assert main(['recover', str(path)]) == 0
    with rd.open_bag(str(path)) as reader:
        stamps = [codec.decode_joint_state(raw).stamp_ns for _, _, raw in reader.messages()]
        (conn,) = reader.connections
    assert conn.topic == '/rwk/outputs' and conn.msgtype == codec.JOINT_STATE
    assert len(stamps) > 200 and stamps == sorted(stamps)
    assert stamps[-1] - stamps[0] == len(stamps) - 1         # none lost in between
    assert_rosbag2_mcap_readable(str(path))


def test_record_on_a_full_disk_says_so_in_one_line_and_keeps_the_bag(
        ros_context, tmp_path, capsys, monkeypatch):
    """Issue 19.6: ``record`` with ENOSPC after 150 kB: exit 2, the file named, a valid bag."""
    import errno
    import os
    from beam_observer.cli import main
    from beam_observer.recorded import writer as wr
    room = {'left': 150_000}

    def full_write(fd, data):
        if room['left'] <= 0:
            raise OSError(errno.ENOSPC, 'No space left on device')
        n = min(len(data), room['left'])
        room['left'] -= n
        return os.write(fd, bytes(data[:n]))
    monkeypatch.setattr(wr, '_write', full_write)
    source = _CountingSource(ros_context, 'full_source', '/rwf/outputs', 0.001)
    path = tmp_path / 'full'
    try:
        rc = main(['record', str(path), '--topics', '/rwf/outputs', '--duration', '20'])
    finally:
        source.close()
    err = capsys.readouterr().err
    assert rc == 2 and err.count('\n') == 1, err
    assert f'no space left on the device writing {path / "full.mcap"}: kept the ' in err
    assert 'closed as a valid bag' in err
    kept = int(err.split('kept the ')[1].split()[0])
    with rd.open_bag(str(path)) as reader:
        stamps = [codec.decode_joint_state(raw).stamp_ns for _, _, raw in reader.messages()]
    assert len(stamps) == kept > 100 and stamps == sorted(stamps)
    assert_rosbag2_mcap_readable(str(path))
