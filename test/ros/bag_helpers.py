"""Synthetic rosbag2 bags for the bag tests and the replay benchmark (no ROS needed)."""

from beam_observer.core.units import NS
from beam_observer.studies.samples import plant_samples
from beam_observer.testing import write_plant_bag  # noqa: F401  (for the bag tests)
import numpy as np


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
