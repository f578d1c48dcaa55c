"""Synthetic rosbag2 bags for the bag tests and the replay benchmark (no ROS needed)."""

import threading

from beam_observer.core.units import NS
from beam_observer.recorded import replay as rp
from beam_observer.ros.record_play import play
from beam_observer.studies.samples import plant_samples
from beam_observer.testing import write_plant_bag  # noqa: F401  (for the bag tests)
import numpy as np
from sensor_msgs.msg import JointState


def offline_estimates(settings, seconds, dt=1e-3):
    """Return the estimate after each output, the observer stepped directly (no bag, no queue)."""
    from beam_observer.core.observer import Observer
    system = settings.system()
    obs = Observer(system, settings.gains, 1.0 / settings['observer.rate'],
                   settings['observer.method'])
    out = []
    prev = None
    u_held = np.zeros(system.n_inputs)
    for stamp, u, y, _, _ in plant_samples(settings, seconds, dt):
        if prev is not None:
            obs.propagate((stamp - prev) / NS, u_held)
        obs.fold_in(y)
        u_held = u
        prev = stamp
        out.append((stamp, np.concatenate([obs.xi, obs.eta])))
    return out


def assert_rosbag2_mcap_readable(path, offered_qos=True):
    """
    Read back with the mcap library what rosbag2_storage_mcap's reader needs (Jazzy).

    Its ``read_metadata`` (``ros2 bag info`` of a bare .mcap) takes the counts and times
    from the Statistics record, each channel's type from its schema, the QoS from the
    channel's ``offered_qos_profiles`` and the rest from a ``rosbag2`` metadata record's
    ``serialized_metadata`` (the BagMetadata YAML); its message reader needs chunk
    indexes.  `offered_qos`: every channel offers a QoS (what `record` writes).
    """
    import os

    from mcap.reader import make_reader
    import yaml
    with open(os.path.join(path, 'metadata.yaml')) as fh:
        info = yaml.safe_load(fh)['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    with open(os.path.join(path, info['relative_file_paths'][0]), 'rb') as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        stats = summary.statistics
        assert stats.message_count == info['message_count'] == sum(counts.values())
        assert stats.message_start_time == info['starting_time']['nanoseconds_since_epoch']
        assert (stats.message_end_time - stats.message_start_time
                == info['duration']['nanoseconds'])
        assert summary.chunk_indexes or not stats.message_count
        for cid, channel in summary.channels.items():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == 'ros2msg' and schema.data
            assert channel.message_encoding == 'cdr'
            assert stats.channel_message_counts.get(cid, 0) == counts[channel.topic]
            # '' (none offered) or the list of version 8, the rmw enums as integers
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles']) or []
            assert all(q['history'] in (0, 1, 2, 3) for q in qos)
            assert qos or not offered_qos
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        assert len(records) == 1
        assert yaml.safe_load(records[0].metadata['serialized_metadata']) == info


def play_into(pipe, ros_context, path):
    """``play --clock`` the bag at `path` in a thread while `pipe` spins, then 0.5 s more."""
    thread = threading.Thread(target=lambda: play(
        path, clock=True, context=ros_context, log=lambda _: None, start_wait=1.0))
    thread.start()
    try:
        pipe.spin_until(lambda: not thread.is_alive(), 30)
        pipe.spin_until(lambda: False, 0.5)
    finally:
        thread.join(30)


def assert_played_bag_gives_the_replay(pipe, ros_context, path, settings, at_least):
    """
    ``play --clock`` the bag at `path` into `pipe`'s observer; its estimates are the replay's.

    Every ``corrected`` estimate the node publishes (more than `at_least`:
    one per timer tick that folded samples in, fewer than the samples when
    the executor takes several ``/clock`` messages before a tick, far fewer
    on a loaded machine) is the replay's of `settings` at its stamp, to
    1e-12; the last is within 50 ms of the bag's end; nothing is rejected
    and no input gap counted.
    """
    published = pipe.record('estimate', JointState, transform=lambda m: (
        m.header.frame_id, m.header.stamp.sec * NS + m.header.stamp.nanosec,
        np.concatenate([m.position, m.velocity])))
    play_into(pipe, ros_context, path)
    counters = (dict(pipe.observer.rejected), pipe.observer.estimator.input_gaps)
    res = rp.replay(path, settings)
    by_stamp = dict(zip(res.stamps, res.states))
    corrected = [(t, z) for f, t, z in published.messages if f == 'corrected']
    assert len(corrected) > at_least, (len(published), counters)
    # the estimates follow the bag to its end (how many there are depends on how many
    # /clock messages the loaded executor takes before a tick; where they end does not)
    assert max(t for t, _ in corrected) >= res.stamps[-1] - 50_000_000, \
        (max(t for t, _ in corrected), res.stamps[-1])
    assert counters == ({}, 0)
    assert all(t in by_stamp for t, _ in corrected)
    worst = max(float(np.max(np.abs(z - by_stamp[t])) / np.max(np.abs(z))) for t, z in corrected)
    assert worst < 1e-12, worst
