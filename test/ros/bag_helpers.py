"""Synthetic rosbag2 bags for the bag tests and the replay benchmark (no ROS needed)."""

from beam_observer.recorded.codec import encode_joint_state, JOINT_STATE, typestore
from beam_observer.recorded.writer import METADATA_VERSION
import numpy as np
from plant_samples import NS, plant_samples  # noqa: F401  (test/, ROS-free; re-exported)


def write_plant_bag(path, settings, seconds, dt=1e-3, namespace='/beam', truth=True,
                    storage='mcap', latency_ns=50_000, compress=False, shuffle_block=0,
                    recv_quantum_ns=0):
    """
    Write a bag as `record` writes it: inputs, outputs (and true_state) per sample.

    ``shuffle_block > 1``: the samples arrive out of stamp order, shuffled
    within blocks of that many samples (receive times still increasing).
    ``recv_quantum_ns > 0``: receive times rounded up to multiples of it, as a
    recorder on simulated time writes them (many messages per log time, the
    clock as coarse as ``/clock`` comes; up, so that no stamp is ahead of it).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    system = settings.system()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(path, version=METADATA_VERSION, storage_plugin=plugin)
    if compress:                 # zstd chunks (what ros2 bag record's MCAP presets write)
        from rosbags.rosbag2 import CompressionFormat, CompressionMode
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    ts = typestore()
    c_in = writer.add_connection(f'{namespace}/inputs', JOINT_STATE, typestore=ts)
    c_out = writer.add_connection(f'{namespace}/outputs', JOINT_STATE, typestore=ts)
    c_true = writer.add_connection(f'{namespace}/true_state', JOINT_STATE, typestore=ts) \
        if truth else None
    samples = list(plant_samples(settings, seconds, dt))
    if shuffle_block > 1:
        rng = np.random.default_rng(1)
        for start in range(0, len(samples), shuffle_block):
            block = samples[start:start + shuffle_block]
            samples[start:start + shuffle_block] = [block[i] for i in
                                                    rng.permutation(len(block))]
    for k, (stamp, u, y, xi, eta) in enumerate(samples):
        recv = samples[0][0] + k * int(round(dt * NS)) + latency_ns
        step = 1000
        if recv_quantum_ns:
            recv, step = -(-recv // recv_quantum_ns) * recv_quantum_ns, 0
        writer.write(c_in, recv, encode_joint_state(stamp, system.input_names, effort=u))
        writer.write(c_out, recv + step,
                     encode_joint_state(stamp, system.output_names, position=y))
        if c_true is not None:
            writer.write(c_true, recv + 2 * step, encode_joint_state(
                stamp, system.mode_names, position=xi, velocity=eta))
    writer.close()
    return path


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
