"""The record heads of the hand-written MCAP scan: a file cut in the data or the summary."""

import struct

from beam_observer.recorded import codec, scan
from beam_observer.recorded.errors import BagError
import pytest

_DATA_END, _FOOTER = 0x0F, 0x02


def _good(path):
    """Write a small chunked .mcap with the mcap library; return its bytes."""
    from mcap.writer import Writer
    msgdef, _ = codec.typestore().generate_msgdef(codec.JOINT_STATE, ros_version=2)
    with open(path, 'wb') as fh:
        writer = Writer(fh, chunk_size=4096, enable_data_crcs=True)
        writer.start(profile='ros2', library='test')
        sid = writer.register_schema(codec.JOINT_STATE, 'ros2msg', msgdef.encode())
        cid = writer.register_channel('/beam/outputs', 'cdr', sid)
        for k in range(200):
            t = (1000 + k) * 1_000_000
            writer.add_message(cid, log_time=t, publish_time=t,
                               data=codec.encode_joint_state(t, ['y1', 'y2'],
                                                             position=[0.1 * k, 0.2]))
        writer.finish()
    return path.read_bytes()


def _records(data):
    """``[(offset, opcode, length)]`` of the records after the magic (up to the footer)."""
    out, off = [], 8
    while off + 9 <= len(data) - 8:
        op, n = struct.unpack_from('<BQ', data, off)
        out.append((off, op, n))
        off += 9 + n
    return out


def _scan_error(path, data):
    path.write_bytes(data)
    with pytest.raises(BagError) as err:
        for _ in scan.mcap_blocks([str(path)], {'/beam/outputs'}):
            pass
    return str(err.value)


def test_the_good_file_scans(tmp_path):
    path = tmp_path / 'good.mcap'
    _good(path)
    assert sum(1 for _ in scan.mcap_blocks([str(path)], {'/beam/outputs'})) >= 2


def test_a_file_cut_in_the_data_section_or_the_summary_is_named_where(tmp_path):
    data = _good(tmp_path / 'good.mcap')
    recs = _records(data)
    data_end = next(off for off, op, _ in recs if op == _DATA_END)
    chunk = next(off for off, op, _ in recs if op == 0x06)
    summary = [(off, op, n) for off, op, n in recs if off > data_end and op != _FOOTER]
    assert summary, 'the library wrote no summary'
    bad = tmp_path / 'bad.mcap'
    # 4 bytes of a record head after the first chunk: no data end record
    assert 'cut short (no data end record); nothing written' in _scan_error(
        bad, data[:chunk + 9 + recs[[r[0] for r in recs].index(chunk)][2] + 4])
    # a record head whose length runs past the end of the file, in the data section
    cut = chunk + 9 + 10
    assert (f'a record declares {struct.unpack_from("<Q", data, chunk + 1)[0]} bytes, 10 '
            'are left in the file') in _scan_error(bad, data[:cut])
    # the same two in the summary
    off, _, n = summary[0]
    assert 'cut short in the summary (no footer); nothing written' in _scan_error(
        bad, data[:off + 4])
    assert f'a summary record declares {n} bytes, 3 are left in the file' in _scan_error(
        bad, data[:off + 9 + 3])
