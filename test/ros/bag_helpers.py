"""Synthetic rosbag2 bags for the bag tests and the replay benchmark (no ROS needed)."""

from beam_observer.ros.bag import encode_joint_state, JOINT_STATE, METADATA_VERSION, typestore
import numpy as np
from plant_samples import NS, plant_samples  # noqa: F401  (test/, ROS-free; re-exported)


def write_plant_bag(path, settings, seconds, dt=1e-3, namespace='/beam', truth=True,
                    storage='mcap', latency_ns=50_000, compress=False, shuffle_block=0):
    """
    Write a bag as `record` writes it: inputs, outputs (and true_state) per sample.

    ``shuffle_block > 1``: the samples arrive out of stamp order, shuffled
    within blocks of that many samples (receive times still increasing).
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
        writer.write(c_in, recv, encode_joint_state(stamp, system.input_names, effort=u))
        writer.write(c_out, recv + 1000,
                     encode_joint_state(stamp, system.output_names, position=y))
        if c_true is not None:
            writer.write(c_true, recv + 2000, encode_joint_state(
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
