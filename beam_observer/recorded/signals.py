"""
A bag's ``inputs`` and ``outputs`` as arrays: the data of ``beam-observer identify``.

`read_signals` reads the two JointState topics of a bag (any bag `replay`
reads: rosbag2 MCAP or sqlite3 directories, bare ``.mcap`` files) through
`beam_observer.recorded.reader` (every MCAP file checked first,
`check_mcap`), in one pass for a regular MCAP bag
(`beam_observer.recorded.scan.mcap_batch`, `decode_joint_states`) and
message by message otherwise.  Outputs are read from ``position``, inputs
from ``effort`` (as ``plant_node`` publishes them); `held_inputs` gives each
output the input held at its stamp.
"""

from dataclasses import dataclass

from beam_observer.recorded.codec import decode_joint_states, MalformedMessage
from beam_observer.recorded.errors import BagError, one_line
from beam_observer.recorded.reader import (check_mcap, connections_of, damaged, iter_messages,
                                           mcap_files, mcap_library_messages, open_bag,
                                           tolerant_decoder)
import numpy as np

TOPICS = {'outputs': '/beam/outputs', 'inputs': '/beam/inputs'}
_FIELD = {'outputs': 0, 'inputs': 2}          # position, effort
_FIELD_NAME = {'outputs': 'position', 'inputs': 'effort'}


@dataclass
class Signal:
    """One topic's samples in stamp order: ``stamps`` (ns), ``values`` (n, len(names))."""

    stamps: np.ndarray
    values: np.ndarray
    names: tuple
    topic: str


def _from_block(kind, topic, decoded):
    stamps, sample, blocks = decoded
    values = blocks[_FIELD[kind]]
    if values.shape[1] != len(sample.name):
        raise BagError(f'{topic}: {values.shape[1]} {_FIELD_NAME[kind]} values for '
                       f'{len(sample.name)} names')
    order = np.argsort(stamps, kind='stable')
    return Signal(stamps[order], values[order], tuple(sample.name), topic)


def _from_samples(kind, topic, samples):
    if not samples:
        raise BagError(f'{topic}: no messages')
    names = tuple(samples[0].name)
    rows, stamps = [], []
    for i, s in enumerate(samples):
        values = (s.position, s.velocity, s.effort)[_FIELD[kind]]
        if tuple(s.name) != names or len(values) != len(names):
            raise BagError(f'{topic}: message {i} has the names '
                           f'{one_line(", ".join(s.name), 80)} and {len(values)} '
                           f'{_FIELD_NAME[kind]} values; the first one has '
                           f'{one_line(", ".join(names), 80)}')
        rows.append(np.asarray(values, float))
        stamps.append(s.stamp_ns)
    stamps = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(stamps, kind='stable')
    return Signal(stamps[order], np.vstack(rows)[order], names, topic)


def read_signals(bag, topics=None):
    """
    Read the ``outputs`` and ``inputs`` of a bag.

    Parameters
    ----------
    bag : str
        A rosbag2 directory or ``.mcap`` file.
    topics : dict, optional
        ``{'outputs': ..., 'inputs': ...}`` (`TOPICS`).

    Returns
    -------
    dict
        ``{'outputs': Signal, 'inputs': Signal}``.

    Raises
    ------
    BagError
        Not a bag, a topic missing or of another type, a message that does
        not decode, names or lengths that change between messages.

    """
    names = {**TOPICS, **(topics or {})}
    files = mcap_files(bag)
    if files is not None:
        check_mcap(files)
    with open_bag(bag) as reader:
        conns = {k: connections_of(reader, names[k]) for k in ('outputs', 'inputs')}
        kind_of = {c.topic: k for k, cs in conns.items() for c in cs}
        if files is not None:
            from beam_observer.recorded.scan import mcap_batch
            total = sum(c.msgcount for cs in conns.values() for c in cs) or 1
            try:
                batch = mcap_batch(files, kind_of, total)
            except Exception as err:
                raise damaged(bag, err) from None
            decoded = {k: decode_joint_states(batch.rows.get(k)) for k in conns}
            if all(d is not None for d in decoded.values()):
                return {k: _from_block(k, names[k], d) for k, d in decoded.items()}
            stream = mcap_library_messages(files, kind_of)
        else:
            selected = [c for cs in conns.values() for c in cs]
            decode = tolerant_decoder()
            stream = ((c.topic, t, decode(raw))
                      for c, t, raw in iter_messages(reader, selected, bag))
        samples = {k: [] for k in conns}
        for topic, _, sample in stream:
            if isinstance(sample, MalformedMessage):
                raise BagError(f'{topic}: a message does not decode ({one_line(sample, 120)})')
            samples[kind_of[topic]].append(sample)
    return {k: _from_samples(k, names[k], s) for k, s in samples.items()}


def held_inputs(outputs, inputs):
    """
    Return the rows of `inputs` held at each output stamp (the last input at or before it).

    Outputs before the first input are dropped: returns ``(keep, u)`` with
    `keep` the indices of the outputs kept and ``u`` (len(keep), k + 1).

    Raises
    ------
    BagError
        No output at or after the first input.

    """
    at = np.searchsorted(inputs.stamps, outputs.stamps, side='right') - 1
    keep = np.flatnonzero(at >= 0)
    if not keep.size:
        raise BagError(f'{inputs.topic}: every input is stamped after the last output')
    return keep, inputs.values[at[keep]]


def write_signals(path, t, u, y, input_names, output_names, topics=None,
                  custom=None):
    """
    Write stamped inputs and outputs as a rosbag2 bag (MCAP) that `read_signals` reads.

    ``outputs`` (y in ``position``) and ``inputs`` (u in ``effort``), both
    stamped ``t`` (s) and received at the stamp, as ``plant_node`` publishes
    them; `custom` (str -> str) goes into the bag's custom data.  The bag
    directory must not exist.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from beam_observer.recorded.codec import encode_joint_states, JOINT_STATE, typestore
    names = {**TOPICS, **(topics or {})}
    stamps = np.round(np.asarray(t, float) * 1e9).astype(np.int64)
    writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        ts = typestore()
        c_out = writer.add_connection(names['outputs'], JOINT_STATE, typestore=ts)
        c_in = writer.add_connection(names['inputs'], JOINT_STATE, typestore=ts)
        for key, value in (custom or {}).items():
            writer.set_custom_data(key, value)
        u, y = np.asarray(u, float), np.asarray(y, float)
        for start in range(0, stamps.size, 4096):
            sl = slice(start, start + 4096)
            raw_in = encode_joint_states(stamps[sl].tolist(), list(input_names),
                                         effort=u[sl])
            raw_out = encode_joint_states(stamps[sl].tolist(), list(output_names), y[sl])
            for stamp, ri, ro in zip(stamps[sl].tolist(), raw_in, raw_out):
                writer.write(c_in, stamp, ri)
                writer.write(c_out, stamp, ro)
    finally:
        writer.close()
