"""A recording survives its recorder (issue 19.6): `BagWriter`, `recover`, disk full."""

import errno
import os
import signal
import subprocess
import sys
import time

from beam_observer.recorded import codec
from beam_observer.recorded import reader as rd
from beam_observer.recorded import writer as wr
from beam_observer.recorded.errors import BagError
from beam_observer.recorded.recover import recover
import numpy as np
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))
NAMES = ['y0', 'y1', 'y2']


def message(k):
    """Return message `k` of a test recording: a JointState whose stamp is k ns."""
    return codec.encode_joint_state(10**9 + k, NAMES, position=[k, 2.0 * k, -k])


def mcap_library_messages(path):
    """
    Return the (topic, log time, stamp) of every message, read by the mcap library.

    Through the summary, as rosbag2's MCAP plugin reads: the footer's CRC, the
    statistics and a chunk index per chunk must be right.
    """
    from mcap.reader import make_reader, SeekingReader
    with open(path, 'rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        assert isinstance(reader, SeekingReader)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, path
        out = [(ch.topic, m.log_time, codec.decode_joint_state(m.data).stamp_ns)
               for _, ch, m in reader.iter_messages(log_time_order=False)]
        assert summary.statistics.message_count == len(out)
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 0
        assert {m.name for m in summary.metadata_indexes} >= {'rosbag2'}
    return out


def bag_messages(path):
    """Return the (topic, log time, stamp) of every message, read through rosbags."""
    with rd.open_bag(path) as reader:
        return [(c.topic, t, codec.decode_joint_state(raw).stamp_ns)
                for c, t, raw in reader.messages()]


def write_bag(path, n, chunk_bytes=2048, finish=True):
    writer = wr.BagWriter(path, chunk_bytes=chunk_bytes)
    a = writer.add_connection('/beam/outputs', codec.JOINT_STATE)
    b = writer.add_connection('/beam/inputs', codec.JOINT_STATE, reliable=False)
    for k in range(n):
        writer.write(a if k % 3 else b, 10**9 + 1000 * k, message(k))
    if finish:
        writer.close()
    return writer


def test_the_bag_directory_is_there_from_the_start_and_chunks_reach_the_disk(tmp_path):
    path = tmp_path / 'rec'
    ticks = [0.0]
    writer = wr.BagWriter(str(path), chunk_bytes=1 << 20, chunk_seconds=1.0,
                          clock=lambda: ticks[0])
    assert path.is_dir() and (path / 'rec.mcap').is_file()
    assert not (path / 'metadata.yaml').exists()
    c = writer.add_connection('/beam/outputs', codec.JOINT_STATE)
    start = os.path.getsize(path / 'rec.mcap')
    for k in range(50):
        writer.write(c, 10**9 + k, message(k))
    assert os.path.getsize(path / 'rec.mcap') == start and writer.on_disk == 0
    ticks[0] = 0.5
    writer.tick()
    assert writer.on_disk == 0            # younger than chunk_seconds: still open
    ticks[0] = 1.0
    writer.tick()                         # a second old: the chunk goes to the disk
    assert writer.on_disk == 50 and os.path.getsize(path / 'rec.mcap') > start + 50 * 60
    # what is on the disk now is what a recovery finds
    writer._out.close()
    report = recover(str(path))
    assert report.messages == 50
    assert [s for _, _, s in bag_messages(str(path))] == [10**9 + k for k in range(50)]


def test_a_closed_bag_reads_back_by_rosbags_and_the_mcap_library(tmp_path):
    path = str(tmp_path / 'b')
    counts = write_bag(path, 400).counts()
    assert counts == {'/beam/outputs': 266, '/beam/inputs': 134}
    expected = [('/beam/outputs' if k % 3 else '/beam/inputs', 10**9 + 1000 * k, 10**9 + k)
                for k in range(400)]
    assert bag_messages(path) == expected
    assert sorted(mcap_library_messages(os.path.join(path, 'b.mcap'))) == sorted(expected)
    with rd.open_bag(path) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles[0].reliability.name
               for c in reader.connections}
    assert qos == {'/beam/outputs': 'RELIABLE', '/beam/inputs': 'BEST_EFFORT'}
    before = open(os.path.join(path, 'b.mcap'), 'rb').read()
    meta = open(os.path.join(path, 'metadata.yaml')).read()
    report = recover(path)
    assert report.line() == f'{path}: complete already, 400 messages: nothing changed'
    assert open(os.path.join(path, 'b.mcap'), 'rb').read() == before
    assert open(os.path.join(path, 'metadata.yaml')).read() == meta


def chunk_ends(mcap_path):
    """Return (end offset, last log time) of every chunk, from the complete file's summary."""
    from mcap.reader import make_reader
    with open(mcap_path, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    return sorted((ci.chunk_start_offset + ci.chunk_length, ci.message_end_time)
                  for ci in summary.chunk_indexes)


def test_recovery_after_a_cut_at_any_byte_keeps_every_complete_chunk(tmp_path):
    """Cut a closed bag anywhere: recovery keeps exactly the messages of the chunks before."""
    ref = str(tmp_path / 'ref')
    write_bag(ref, 300, chunk_bytes=1500)
    data = open(os.path.join(ref, 'ref.mcap'), 'rb').read()
    chunks = chunk_ends(os.path.join(ref, 'ref.mcap'))
    ends, per_chunk = [e for e, _ in chunks], [t for _, t in chunks]
    assert len(ends) >= 10
    expected_all = bag_messages(ref)
    rng = np.random.default_rng(5)
    cuts = {int(c) for c in rng.integers(8, len(data), 40)}
    cuts = sorted(cuts | {ends[0], ends[0] - 1, ends[3] + 1})
    for i, cut in enumerate(cuts):
        path = tmp_path / f'cut{i}'
        path.mkdir()
        (path / f'cut{i}.mcap').write_bytes(data[:cut])
        complete = sum(1 for e in ends if e <= cut)
        last_time = per_chunk[complete - 1] if complete else None
        expected = [m for m in expected_all if last_time is not None and m[1] <= last_time]
        if complete == 0:
            # nothing complete: an empty but valid bag
            report = recover(str(path))
            assert report.messages == 0
            continue
        report = recover(str(path))
        assert report.messages == len(expected), (cut, complete)
        assert bag_messages(str(path)) == expected, cut
        assert sorted(mcap_library_messages(str(path / f'cut{i}.mcap'))) == sorted(expected)
        assert 'recovered' in report.line() and '\n' not in report.line()


KILLED = r"""
import sys, time
sys.path.insert(0, {root!r})
from beam_observer.recorded import codec, writer as wr
w = wr.BagWriter({path!r}, chunk_bytes=1 << 30, chunk_seconds=0.05)
c = w.add_connection('/beam/outputs', codec.JOINT_STATE)
k = 0
while True:
    w.write(c, 10**9 + 1000 * k, codec.encode_joint_state(10**9 + k, ['y0'], position=[k]))
    k += 1
    before = w.on_disk
    w.tick()
    if w.on_disk != before:
        print(w.on_disk, flush=True)
    time.sleep(0.0005)
"""


def test_a_recorder_killed_with_sigkill_leaves_a_bag_that_recover_restores(tmp_path):
    """SIGKILL mid-recording: every chunk that reached the disk is recovered."""
    path = str(tmp_path / 'k1')
    proc = subprocess.Popen([sys.executable, '-c', KILLED.format(root=ROOT, path=path)],
                            stdout=subprocess.PIPE, text=True)
    on_disk = 0
    try:
        deadline = time.monotonic() + 60
        while on_disk < 400 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            on_disk = int(line)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert on_disk >= 400, on_disk
    assert os.path.isdir(path) and not os.path.exists(os.path.join(path, 'metadata.yaml'))
    with pytest.raises(BagError):           # not readable as it is
        bag_messages(path)
    from beam_observer.cli import main
    assert main(['recover', path]) == 0
    got = bag_messages(path)
    # every message that was on the disk when its count was printed, and in order
    assert len(got) >= on_disk
    assert [s for _, _, s in got] == [10**9 + k for k in range(len(got))]
    assert os.path.exists(os.path.join(path, 'metadata.yaml'))
    assert sorted(mcap_library_messages(os.path.join(path, 'k1.mcap'))) == sorted(got)


class Full:
    """``os.write`` on a disk with `room` bytes left: ENOSPC after them (a partial write)."""

    def __init__(self, room):
        self.room = room

    def __call__(self, fd, data):
        if self.room <= 0:
            raise OSError(errno.ENOSPC, 'No space left on device')
        n = min(len(data), self.room)
        self.room -= n
        return os.write(fd, bytes(data[:n]))


@pytest.mark.parametrize('room', [3000, 20_000, 20_001, 55_555])
def test_a_full_disk_keeps_what_was_written_and_names_the_file(room, tmp_path, monkeypatch):
    path = str(tmp_path / 'full')
    monkeypatch.setattr(wr, '_write', Full(room))
    writer = wr.BagWriter(path, chunk_bytes=2048)
    c = writer.add_connection('/beam/outputs', codec.JOINT_STATE)
    with pytest.raises(wr.DiskFull) as err:
        for k in range(100_000):
            writer.write(c, 10**9 + 1000 * k, message(k))
    text = str(err.value)
    assert '\n' not in text and os.path.join(path, 'full.mcap') in text, text
    assert err.value.finished and f'kept the {err.value.messages} messages' in text
    assert writer.closed
    got = bag_messages(path)                 # a valid bag: the complete chunks
    assert len(got) == err.value.messages > 0
    assert sorted(mcap_library_messages(os.path.join(path, 'full.mcap'))) == sorted(got)
    assert [s for _, _, s in got] == [10**9 + k for k in range(len(got))]
    assert os.path.getsize(os.path.join(path, 'full.mcap')) > room * 0.5
    assert writer.close() == {'/beam/outputs': writer.topics[0]['message_count']}


def test_recover_refuses_what_is_not_a_bag_in_one_line(tmp_path, capsys):
    from beam_observer.cli import main
    (tmp_path / 'junk.mcap').write_bytes(b'not mcap at all')
    (tmp_path / 'empty').mkdir()
    for arg in (str(tmp_path / 'none'), str(tmp_path / 'junk.mcap'), str(tmp_path / 'empty'),
                str(tmp_path / 'x\x1b[2J')):
        assert main(['recover', arg]) == 2
        err = capsys.readouterr().err
        assert err.count('\n') == 1 and err.rstrip('\n').isprintable(), err


# -- recover writes in place: a hostile bag must not make it write elsewhere or lose data ----

def killed_bag(tmp_path, name, n=300, chunk_bytes=1500):
    """Return (directory, its .mcap, the bytes) of a bag whose recorder died (no end)."""
    writer = write_bag(str(tmp_path / name), n, chunk_bytes=chunk_bytes, finish=False)
    writer._out.flush()
    path = tmp_path / name / f'{name}.mcap'
    return tmp_path / name, path, path.read_bytes()


def top_records(data):
    """``[(offset, opcode, length)]`` of the top-level records after the magic."""
    import struct
    out, off = [], 8
    while off + 9 <= len(data):
        op, n = struct.unpack_from('<BQ', data, off)
        out.append((off, op, n))
        off += 9 + n
    return out


def recover_peak(bag):
    """Recover `bag`; return its report and the peak of Python memory allocated meanwhile."""
    import tracemalloc
    tracemalloc.start()
    try:
        report = recover(str(bag))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return report, peak


@pytest.mark.parametrize('link', ['file', 'listed'])
def test_recover_does_not_follow_a_link_out_of_the_bag(tmp_path, capsys, link):
    """A bag's ``*.mcap`` that is a symbolic link (or has other hard links) is not written."""
    from beam_observer.cli import main
    _, outside, data = killed_bag(tmp_path, 'victim')
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'bag.mcap').symlink_to(outside)
    if link == 'listed':
        (bag / 'metadata.yaml').write_text(
            'rosbag2_bagfile_information: {relative_file_paths: [bag.mcap]}\n')
    assert main(['recover', str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'bag.mcap' in err and 'link' in err, err
    assert outside.read_bytes() == data
    (bag / 'bag.mcap').unlink()
    os.link(outside, bag / 'bag.mcap')
    assert main(['recover', str(bag)]) == 2
    assert 'link' in capsys.readouterr().err
    assert outside.read_bytes() == data


def test_recover_does_not_write_through_a_planted_temporary_name(tmp_path):
    """``metadata.yaml.tmp`` planted as a link to a file elsewhere: that file is untouched."""
    bag, _, _ = killed_bag(tmp_path, 'bag')
    precious = tmp_path / 'precious'
    precious.write_text('keep me\n')
    (bag / 'metadata.yaml.tmp').symlink_to(precious)
    assert 'recovered' in recover(str(bag)).line()
    assert precious.read_text() == 'keep me\n'
    assert not (bag / 'metadata.yaml').is_symlink()
    assert len(bag_messages(str(bag))) > 0


def test_a_corrupt_chunk_with_good_data_after_it_is_not_cut(tmp_path, capsys):
    """A flipped bit in an early chunk of an unfinished file: refused, the file unchanged."""
    from beam_observer.cli import main
    bag, path, data = killed_bag(tmp_path, 'bag')
    chunks = [r for r in top_records(data) if r[1] == 0x06]
    assert len(chunks) >= 5
    off, _, n = chunks[1]
    bad = bytearray(data)
    bad[off + 9 + n - 20] ^= 0x04                   # inside a message of the second chunk
    path.write_bytes(bytes(bad))
    assert main(['recover', str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and f'offset {off}' in err and 'CRC' in err, err
    assert path.read_bytes() == bytes(bad)
    assert not (bag / 'metadata.yaml').exists()


def test_a_zero_filled_end_is_dropped(tmp_path):
    """Zeros after the last chunk (a crash that extended the file): not kept as records."""
    bag, path, data = killed_bag(tmp_path, 'bag')
    path.write_bytes(data + bytes(4096))
    report = recover(str(bag))
    assert report.files[0].cut_bytes == 4096
    assert 0 not in {op for _, op, _ in top_records(path.read_bytes()[:-8])}
    assert len(bag_messages(str(bag))) == report.messages > 0


@pytest.mark.parametrize('compression', ['lz4', 'zstd'])
def test_a_decompression_bomb_costs_recover_at_most_what_it_declares(tmp_path, compression):
    """A chunk declaring 64 KiB that expands to 256 MiB: decompression stops past 64 KiB."""
    import struct
    bag, path, data = killed_bag(tmp_path, 'bag')
    piece = bytes(8 << 20)
    if compression == 'zstd':
        import zstandard
        packed = zstandard.ZstdCompressor().compress(bytes(256 << 20))  # content size: 256 MiB
    else:
        import lz4.frame
        comp = lz4.frame.LZ4FrameCompressor()
        packed = comp.begin() + b''.join(comp.compress(piece) for _ in range(32)) + comp.flush()
    body = (struct.pack('<QQQI', 0, 0, 1 << 16, 0) + struct.pack('<I', len(compression))
            + compression.encode() + struct.pack('<Q', len(packed)) + packed)
    path.write_bytes(data + b'\x06' + struct.pack('<Q', len(body)) + body)
    report, peak = recover_peak(bag)
    assert peak < 32 << 20, peak
    assert report.messages == len(bag_messages(str(bag))) > 0


def test_a_bad_file_in_a_bag_of_several_changes_none_of_them(tmp_path, capsys):
    """A torn ``a.mcap`` beside a ``b.mcap`` that is not MCAP: refused before ``a`` is cut."""
    from beam_observer.cli import main
    bag, path, data = killed_bag(tmp_path, 'bag')
    (bag / 'zz.mcap').write_bytes(b'not mcap at all')
    assert main(['recover', str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'zz.mcap' in err and 'nothing changed' in err, err
    assert path.read_bytes() == data and not (bag / 'metadata.yaml').exists()


def test_an_os_error_names_its_file_escaped(tmp_path, capsys, monkeypatch):
    """The bag commands printed ``OSError.filename`` raw (a name from the bag directory)."""
    from beam_observer import cli
    from beam_observer.recorded import recover as rc

    def fail(path):
        raise OSError(errno.EROFS, 'Read-only file system', str(path) + '/x\n\x1b[31mFAKE.mcap')
    monkeypatch.setattr(rc, 'recover', fail)
    assert cli.main(['recover', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and '\x1b' not in err and 'Read-only' in err, err


def test_recover_skips_a_large_attachment_without_reading_it(tmp_path):
    """A 96 MiB attachment in an unfinished file was read whole into memory."""
    import struct
    bag, path, data = killed_bag(tmp_path, 'bag')
    with open(path, 'ab') as fh:
        fh.write(b'\x09' + struct.pack('<Q', 96 << 20))
        fh.truncate(len(data) + 9 + (96 << 20))           # (sparse: zeros, a torn write)
    with open(path, 'ab') as fh:
        fh.write(b'\x06' + struct.pack('<Q', 10))          # and a torn chunk after it
    report, peak = recover_peak(bag)
    assert peak < 16 << 20, peak
    assert report.messages == len(bag_messages(str(bag))) > 0
