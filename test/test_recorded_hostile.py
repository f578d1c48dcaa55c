"""
Hostile and damaged bags (issue 19, items 2-5 and 8), without ROS.

The bags are built here: with the mcap library's writer (which stores the
chunk, data-section and summary CRCs, as rosbag2's does), then changed byte
by byte with this file's own record walk (`records`, independent of
`beam_observer.recorded.scan`), or with rosbags for rosbag2 directories.
Every refusal is checked on every reading path (the scan, the mcap library,
rosbags; clock stamp and receive) and by the CLI (exit 2, one line, no CSV).
"""

import os
from pathlib import Path
import shutil
import struct
import zlib

from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.recorded import codec, scan
from beam_observer.recorded import reader as rd
from beam_observer.recorded import replay as rp
from beam_observer.recorded.errors import BagError
from beam_observer.studies.samples import plant_samples
import numpy as np
import pytest

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'beam.yaml'
#: (reader, clock) of every path a replay can take through an MCAP file
PATHS = [('auto', 'stamp'), ('mcap', 'stamp'), ('rosbags', 'stamp'), ('auto', 'receive'),
         ('rosbags', 'receive')]


@pytest.fixture(scope='module')
def settings():
    return Settings({**load_parameter_file(str(CONFIG)), 'modes': 8})


def messages(settings, seconds=0.1, t0_ns=1000 * codec.NS):
    """``[(topic, receive_ns, raw)]``: the plant's inputs and outputs, as `record` writes them."""
    system = settings.system()
    out = []
    for t, u, y, _, _ in plant_samples(settings, seconds, t0_ns=t0_ns):
        out.append(('/beam/inputs', t + 50_000,
                    codec.encode_joint_state(t, system.input_names, effort=u)))
        out.append(('/beam/outputs', t + 51_000,
                    codec.encode_joint_state(t, system.output_names, position=y)))
    return out


def write_mcap(path, msgs, compression='none', chunk_size=1 << 20, topics=()):
    """Write `msgs` to a bare .mcap with the mcap library (CRCs stored), `topics` first."""
    from mcap.writer import CompressionType, Writer
    msgdef, _ = codec.typestore().generate_msgdef(codec.JOINT_STATE, ros_version=2)
    with open(path, 'wb') as fh:
        writer = Writer(fh, chunk_size=chunk_size, enable_data_crcs=True,
                        compression=CompressionType[compression.upper()])
        writer.start(profile='ros2', library='test')
        sid = writer.register_schema(codec.JOINT_STATE, 'ros2msg', msgdef.encode())
        ids = {}
        for topic in [*topics, *(m[0] for m in msgs)]:
            if topic not in ids:
                ids[topic] = writer.register_channel(topic, 'cdr', sid)
        for topic, t, raw in msgs:
            writer.add_message(ids[topic], log_time=t, data=raw, publish_time=t)
        writer.finish()
    return str(path)


def records(data, start=8, stop=None):
    """``[(offset, opcode, length)]`` of the records in ``data[start:stop]`` (the body at +9)."""
    stop = len(data) - 8 if stop is None else stop
    out, off = [], start
    while off + 9 <= stop:
        op, n = struct.unpack_from('<BQ', data, off)
        out.append((off, op, n))
        off += 9 + n
    return out


def chunk_parts(data, off):
    """Return ``(records_start, records_length)`` of the chunk record at `off` (uncompressed)."""
    body = off + 9
    (n,) = struct.unpack_from('<I', data, body + 28)           # compression string
    (length,) = struct.unpack_from('<Q', data, body + 32 + n)
    return body + 40 + n, length


def fix_crcs(data):
    """Recompute the chunk (uncompressed), data-section and summary CRCs of changed bytes."""
    recs = records(data)
    for off, op, _ in recs:
        if op == 0x06:
            start, n = chunk_parts(data, off)
            struct.pack_into('<I', data, off + 9 + 24, zlib.crc32(data[start:start + n]))
    end = next(off for off, op, _ in recs if op == 0x0F)
    struct.pack_into('<I', data, end + 9, zlib.crc32(data[:end]))
    foot = next(off for off, op, _ in recs if op == 0x02)
    (summary,) = struct.unpack_from('<Q', data, foot + 9)
    if summary:
        struct.pack_into('<I', data, foot + 9 + 16, zlib.crc32(data[summary:foot + 9 + 16]))
    return data


def replay_line(path, settings, reader, clock):
    """Return the one line of the `BagError` a replay raises, or the result."""
    try:
        return rp.replay(str(path), settings, reader=reader, clock=clock)
    except BagError as err:
        return str(err)


def assert_refused(path, settings, capsys, tmp_path, expect):
    """Check that every path refuses `path` with one line holding `expect`, the CLI too."""
    lines = {replay_line(path, settings, r, c) for r, c in PATHS}
    assert len(lines) == 1, lines
    line = lines.pop()
    assert isinstance(line, str) and expect in line and '\n' not in line, line
    before = set(os.listdir(tmp_path))
    out_csv = tmp_path / 'e.csv'
    rc = main(['replay', str(path), '--modes', '8', '--csv', str(out_csv), '--quiet'])
    out, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and expect in err, (out, err)
    assert set(os.listdir(tmp_path)) == before         # no CSV, no temporary file
    return line


def changed(tmp_path, good, change, name='bad.mcap', crcs=True):
    """Write a copy of the file `good` with ``change(bytearray)`` applied (CRCs recomputed)."""
    data = bytearray(Path(good).read_bytes())
    change(data)
    if crcs:
        fix_crcs(data)
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return path


@pytest.fixture
def good(tmp_path, settings):
    """Return a bag of the mcap library: a few uncompressed chunks, CRCs stored."""
    (tmp_path / 'src').mkdir()
    path = write_mcap(tmp_path / 'src' / 'good.mcap', messages(settings), chunk_size=16 << 10)
    res = rp.replay(path, settings)
    assert res.outputs == 100 and len(res.stamps) == 100 and not res.rejected
    return path


def first(data, op):
    return next(r for r in records(data) if r[1] == op)


# -- 19.4: every CRC that is present, every length against the file ---------------------

def test_a_flipped_bit_in_a_chunk_is_refused_by_every_path(tmp_path, good, settings, capsys):
    def flip(data):
        off, _, n = first(data, 0x06)
        data[off + 9 + n - 30] ^= 0x04          # inside the last message's values

    assert_refused(changed(tmp_path, good, flip, crcs=False), settings, capsys, tmp_path,
                   'chunk checksum mismatch')

    def flip_no_data_crc(data):                 # only the chunk's own CRC can tell
        flip(data)
        struct.pack_into('<I', data, first(data, 0x0F)[0] + 9, 0)

    assert_refused(changed(tmp_path, good, flip_no_data_crc, 'b2.mcap', crcs=False), settings,
                   capsys, tmp_path, 'chunk checksum mismatch')


def test_data_section_and_summary_crcs_are_checked(tmp_path, good, settings, capsys):
    def library(data):                          # the header's library name: in no other CRC
        data[first(data, 0x01)[0] + 9 + 4 + 4 + 4] ^= 0x01

    assert_refused(changed(tmp_path, good, library, crcs=False), settings, capsys, tmp_path,
                   'data section checksum mismatch')

    def statistics(data):                       # the summary's message count
        data[first(data, 0x0B)[0] + 9] ^= 0x01

    assert_refused(changed(tmp_path, good, statistics, 's.mcap', crcs=False), settings,
                   capsys, tmp_path, 'summary checksum mismatch')


@pytest.mark.parametrize('what, value, expect', [
    ('record', 1 << 63, 'a record declares 9223372036854775808 bytes'),
    ('records', 1 << 63, 'declares 9223372036854775808 bytes of records'),
    ('uncompressed', 1 << 62, 'declares 4611686018427387904 bytes uncompressed, more than '
     'the limit of 268435456 bytes'),
    ('index', 12345, 'a chunk index points at 12345'),
])
def test_lengths_are_checked_against_the_file(tmp_path, good, settings, capsys, what, value,
                                              expect):
    def change(data):
        off, _, n = first(data, 0x06)
        if what == 'record':
            struct.pack_into('<Q', data, off + 1, value)
        elif what == 'records':
            start, _ = chunk_parts(data, off)
            struct.pack_into('<Q', data, start - 8, value)
        elif what == 'uncompressed':
            struct.pack_into('<Q', data, off + 9 + 16, value)
        else:
            struct.pack_into('<Q', data, first(data, 0x08)[0] + 9 + 16, value)

    assert_refused(changed(tmp_path, good, change, crcs=what != 'record'), settings, capsys,
                   tmp_path, expect)


def chunk_index_pairs(data, off):
    """Return ``(at, channel, offset)`` of each message index pair of the chunk index at `off`."""
    (n,) = struct.unpack_from('<I', data, off + 9 + 32)
    return [(off + 9 + 36 + 10 * k, *struct.unpack_from('<HQ', data, off + 9 + 36 + 10 * k))
            for k in range(n // 10)]


@pytest.mark.parametrize('lie', ['compressed', 'uncompressed', 'times', 'message_time',
                                 'indexes'])
def test_the_indexes_rosbags_follows_must_be_the_chunks(tmp_path, good, settings, capsys, lie):
    """Check that what the index says (which rosbags follows) must be what the chunk holds."""
    def change(data):
        index = first(data, 0x08)[0]
        (n,) = struct.unpack_from('<I', data, index + 9 + 32)
        comp = index + 9 + 36 + n + 8                  # the compression string
        if lie == 'compressed':                        # rosbags reads that many bytes
            struct.pack_into('<Q', data, comp + 4, struct.unpack_from('<Q', data, comp + 4)[0]
                             - 100)
        elif lie == 'uncompressed':
            struct.pack_into('<Q', data, comp + 4 + 8, 12345)
        elif lie == 'times':                           # the index ends before the chunk does
            struct.pack_into('<Q', data, index + 9 + 8,
                             struct.unpack_from('<Q', data, index + 9 + 8)[0] - 1)
        elif lie == 'message_time':                    # a message after its chunk's end
            off, _, _ = first(data, 0x06)
            start, length = chunk_parts(data, off)
            last = [r for r in records(data, start, start + length) if r[1] == 0x05][-1]
            struct.pack_into('<Q', data, last[0] + 9 + 6, 1 << 62)
        else:                                          # the indexes list another channel
            for at, _, offset in chunk_index_pairs(data, index):
                struct.pack_into('<H', data, at, 99)
                struct.pack_into('<H', data, offset + 9, 99)

    expect = {'message_time': 'a message logged outside the time range its chunk declares',
              'indexes': 'do not list its messages'}.get(lie, 'does not match the chunk')
    assert_refused(changed(tmp_path, good, change), settings, capsys, tmp_path, expect)


# -- 19.3: a chunk's uncompressed size is capped, decompressed as a stream --------------

def bomb(tmp_path, good, compression, declared, actual, name='bomb.mcap'):
    """Return `good` with its first chunk replaced: `declared` bytes that expand to `actual`."""
    piece = bytes(8 << 20)
    if compression == 'zstd':
        import zstandard
        comp = zstandard.ZstdCompressor().compressobj()        # no content size in the frame
        packed = b''.join(comp.compress(piece) for _ in range(actual // len(piece)))
        packed += comp.flush()
    else:
        import lz4.frame
        comp = lz4.frame.LZ4FrameCompressor()
        packed = comp.begin() + b''.join(comp.compress(piece)
                                         for _ in range(actual // len(piece))) + comp.flush()
    data = Path(good).read_bytes()
    off, _, n = first(data, 0x06)
    body = (struct.pack('<QQQI', 0, 0, declared, 0) + struct.pack('<I', len(compression))
            + compression.encode() + struct.pack('<Q', len(packed)) + packed)
    data = bytearray(data[:off] + b'\x06' + struct.pack('<Q', len(body)) + body
                     + data[off + 9 + n:])
    struct.pack_into('<I', data, first(data, 0x0F)[0] + 9, 0)           # no data CRC
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return path


def test_a_zstd_chunk_beyond_a_small_cap_is_refused(tmp_path, settings, capsys, monkeypatch):
    (tmp_path / 'src').mkdir()
    path = write_mcap(tmp_path / 'src' / 'z.mcap', messages(settings), 'zstd',
                      chunk_size=64 << 10)
    assert rp.replay(path, settings).outputs == 100          # under the default cap
    monkeypatch.setattr(scan, 'MAX_CHUNK_BYTES', 32 << 10)
    assert_refused(path, settings, capsys, tmp_path, 'more than the limit of 32768 bytes')


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_a_chunk_that_expands_past_what_it_declares_is_refused(tmp_path, good, settings,
                                                               capsys, compression):
    path = bomb(tmp_path, good, compression, 1 << 16, 64 << 20)
    assert_refused(path, settings, capsys, tmp_path,
                   'a chunk expands to more than the 65536 bytes it declares')


MEMORY_PROBE = """
import json, resource, sys, tracemalloc
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.recorded import replay as rp, scan
from beam_observer.recorded.errors import BagError
import numpy as np
config, good, bad, cap = sys.argv[1:5]
scan.MAX_CHUNK_BYTES = int(cap)
settings = Settings({**load_parameter_file(config), 'modes': 8})
for reader in rp.READERS:              # every lazy import and the estimator, before the baseline
    rp.replay(good, settings, reader=reader)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
tracemalloc.start()
lines = []
for reader, clock in [('auto', 'stamp'), ('mcap', 'stamp'), ('rosbags', 'receive')]:
    try:
        rp.replay(bad, settings, reader=reader, clock=clock)
        lines.append('accepted')
    except BagError as err:
        lines.append(str(err))
traced = tracemalloc.get_traced_memory()[1]
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({'kib': peak - base, 'traced': traced, 'lines': lines}))
"""


@pytest.mark.parametrize('compression, declared', [('zstd', 8 << 20), ('lz4', 8 << 20),
                                                   ('zstd', 512 << 20)])
def test_a_decompression_bomb_costs_at_most_the_cap(tmp_path, good, compression, declared):
    """512 MiB of zeros (a few kB packed) behind a chunk: the peak RSS grows by the cap at most."""
    import json
    import subprocess
    import sys
    cap = 16 << 20
    path = bomb(tmp_path, good, compression, declared, 512 << 20)
    assert path.stat().st_size < 4 << 20
    out = subprocess.run([sys.executable, '-c', MEMORY_PROBE, str(CONFIG), good, str(path),
                          str(cap)], capture_output=True, text=True, timeout=300, check=True)
    probe = json.loads(out.stdout)
    expect = ('more than the limit of 16777216 bytes' if declared > cap
              else f'more than the {declared} bytes it declares')
    assert all(expect in line for line in probe['lines']), probe
    # at most twice the cap (the 512 MiB decompressed would be 32 times it): the peak of
    # what Python, numpy and the decompressors' bytes allocated during the refusals
    # (tracemalloc), and the process's peak resident size (ru_maxrss, KiB on Linux) beyond
    # the warm-up's
    assert probe['traced'] < 2 * cap and probe['kib'] * 1024 < 2 * cap, probe


def test_a_bag_too_large_once_decompressed_is_streamed(tmp_path, settings, monkeypatch):
    (tmp_path / 'src').mkdir()
    path = write_mcap(tmp_path / 'src' / 'z.mcap', messages(settings, 0.5), 'zstd',
                      chunk_size=64 << 10)
    whole = rp.replay(path, settings)
    assert whole.one_pass
    size = os.path.getsize(path)
    monkeypatch.setattr(rp, 'ONE_PASS_MAX_BYTES', 2 * size)      # the file fits, its records not
    streamed = rp.replay(path, settings)
    assert not streamed.one_pass and streamed.stamps == whole.stamps


# -- 19.5: metadata.yaml names plain files inside the bag directory only ---------------

def write_rosbag2(path, msgs, compression=None, storage='mcap'):
    """
    Write a rosbag2 directory (MCAP storage, metadata.yaml) with rosbags; return its file.

    `compression`: ``file`` or ``message`` (rosbags' zstd compression), or None;
    `storage`: ``mcap`` or ``sqlite3`` (then the database is returned).
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(path, version=8, storage_plugin=plugin)
    if compression:
        writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    writer.open()
    conns = {}
    for topic, t, raw in msgs:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, codec.JOINT_STATE,
                                                 typestore=codec.typestore())
        writer.write(conns[topic], t, raw)
    writer.close()
    return next(Path(path).glob('*.mcap*' if storage == 'mcap' else '*.db3'))


def set_files(bag, names):
    import yaml
    meta = Path(bag) / 'metadata.yaml'
    info = yaml.safe_load(meta.read_text())
    info['rosbag2_bagfile_information']['relative_file_paths'] = names
    meta.write_text(yaml.safe_dump(info))


@pytest.fixture
def two_bags(tmp_path, settings):
    """Return a rosbag2 bag of 0.1 s and, outside it, the file of another of 0.2 s."""
    bag = tmp_path / 'bag'
    inner = write_rosbag2(bag, messages(settings, 0.1))
    outer = write_rosbag2(tmp_path / 'secret', messages(settings, 0.2))
    assert rp.replay(str(bag), settings).outputs == 100
    return bag, inner, outer


@pytest.mark.parametrize('name', ['../secret/secret.mcap', 'ABS', 'sub/bag.mcap', '..',
                                  'a\nb.mcap', 'a\\b.mcap'])
def test_metadata_naming_files_elsewhere_is_refused(tmp_path, settings, capsys, two_bags,
                                                    name):
    bag, inner, outer = two_bags
    name = str(outer) if name == 'ABS' else name
    (bag / 'sub').mkdir()
    shutil.copy(inner, bag / 'sub' / 'bag.mcap')
    decoy = bag / Path(name).name                  # what rosbags would read: the basename
    if not decoy.exists() and Path(name).name not in ('', '..'):
        inner.rename(decoy)
    set_files(bag, [name])
    line = assert_refused(bag, settings, capsys, tmp_path,
                          'only plain file names inside the bag directory are allowed')
    assert repr(name)[1:40] in line                       # escaped, cut short


def test_a_symbolic_link_out_of_the_bag_is_refused(tmp_path, settings, capsys, two_bags):
    bag, inner, outer = two_bags
    (bag / 'link.mcap').symlink_to(outer)
    set_files(bag, ['link.mcap'])
    assert_refused(bag, settings, capsys, tmp_path, 'a symbolic link out of the bag directory')
    # a link to a file of the bag itself is the bag's file
    (bag / 'link.mcap').unlink()
    (bag / 'link.mcap').symlink_to(inner.name)
    assert rp.replay(str(bag), settings).outputs == 100


@pytest.mark.parametrize('lie', ['none', 'None', 'suffix'])
def test_metadata_cannot_turn_the_checks_off(tmp_path, settings, capsys, two_bags, lie):
    """
    Check that what rosbags reads as MCAP is checked whatever the metadata calls it.

    rosbags reads ``compression_mode: none`` as uncompressed and reads the
    listed files by ``storage_identifier``, whatever their suffix; a chunk
    that declares 2^62 bytes (which rosbags does not check) in such a bag
    must be refused as it is in a plain one.
    """
    import yaml
    bag, inner, _ = two_bags

    def uncompressed(data):
        struct.pack_into('<Q', data, first(data, 0x06)[0] + 9 + 16, 1 << 62)

    changed(bag, inner, uncompressed, name=inner.name)
    expect = 'declares 4611686018427387904 bytes uncompressed'
    with pytest.raises(BagError, match=expect):
        rp.replay(str(bag), settings)
    meta = bag / 'metadata.yaml'
    info = yaml.safe_load(meta.read_text())
    if lie == 'suffix':
        inner.rename(bag / 'bag.db')
        info['rosbag2_bagfile_information']['relative_file_paths'] = ['bag.db']
    else:
        info['rosbag2_bagfile_information']['compression_mode'] = lie
    meta.write_text(yaml.safe_dump(info))
    assert_refused(bag, settings, capsys, tmp_path, expect)
    with pytest.raises(BagError, match=expect):
        with rd.open_bag(str(bag)):            # play's way in
            pass


# -- 19.8: every path gives the same answer --------------------------------------------

def results(path, settings):
    """Return ``{(reader, clock): (estimates, rejected, counters) or the error line}``."""
    out = {}
    for reader, clock in PATHS:
        res = replay_line(path, settings, reader, clock)
        out[reader, clock] = res if isinstance(res, str) else (
            res.stamps, [s.tolist() for s in res.states], res.rejected, res.counters)
    return out


def assert_same_everywhere(path, settings):
    """Check that every reader gives the same replay of `path`, per clock; return one."""
    got = results(path, settings)
    for clock in ('stamp', 'receive'):
        ones = [v for (_, c), v in got.items() if c == clock]
        assert all(v == ones[0] for v in ones), clock
    return got


def effort_count_at(raw, n):
    """Return the offset of the effort count of an input JointState of `n` values."""
    ats = [at for at in (len(raw) - 8 * n - 4, len(raw) - 8 * n - 8)
           if struct.unpack_from('<I', raw, at)[0] == n]
    assert len(ats) == 1
    return ats[0]


def test_the_layout_cache_still_checks_the_array_counts(tmp_path, settings):
    msgs = messages(settings, 0.1)
    n = settings.system().n_inputs
    k = 20                                          # an input, the tenth
    assert msgs[k][0] == '/beam/inputs' and len(msgs[k][2]) == len(msgs[k - 2][2])
    hostile = bytearray(msgs[k][2])
    struct.pack_into('<I', hostile, effort_count_at(hostile, n), 10**9)
    hostile = bytes(hostile)
    # the previous input's length and names: a decoder that has seen it refuses it as a
    # fresh one does, and as rosbags does
    warm = codec.JointStateDecoder()
    warm(msgs[k - 2][2])
    for decode in (warm, codec.JointStateDecoder()):
        with pytest.raises(codec.MalformedMessage):
            decode(hostile)
    with pytest.raises(Exception):
        codec.typestore().deserialize_cdr(hostile, codec.JOINT_STATE)
    msgs[k] = (msgs[k][0], msgs[k][1], hostile)
    (tmp_path / 'src').mkdir()
    got = assert_same_everywhere(write_mcap(tmp_path / 'src' / 'c.mcap', msgs), settings)
    for (_, clock), value in got.items():
        # one estimate per output (stamp); per tick that folded outputs in (receive)
        assert value[2] == {('inputs', 'malformed'): 1}
        assert len(value[0]) == 100 or clock == 'receive' and len(value[0]) > 90, clock


def test_a_channel_id_declared_again_for_another_topic_is_refused(tmp_path, settings,
                                                                  capsys):
    msgs = messages(settings, 0.2)
    half = len(msgs) // 2
    ghost = [('/beam/ghost', t + 500, raw) for topic, t, raw in msgs[half:]
             if topic == '/beam/outputs']
    msgs = sorted(msgs + ghost, key=lambda m: m[1])
    (tmp_path / 'src').mkdir()
    good = write_mcap(tmp_path / 'src' / 'g.mcap', msgs, chunk_size=16 << 10)
    assert rp.replay(good, settings).outputs == 200

    def redeclare(data):
        ids = {}
        for off, op, _ in records(data):
            if op != 0x06:
                continue
            start, n = chunk_parts(data, off)
            for at, inner, _ in records(data, start, start + n):
                if inner == 0x04:
                    (size,) = struct.unpack_from('<I', data, at + 13)
                    topic = bytes(data[at + 17:at + 17 + size]).decode()
                    ids[topic] = struct.unpack_from('<H', data, at + 9)[0]
                    if topic == '/beam/ghost':
                        struct.pack_into('<H', data, at + 9, ids['/beam/outputs'])
                elif inner == 0x05 and '/beam/ghost' in ids and \
                        struct.unpack_from('<H', data, at + 9)[0] == ids['/beam/ghost']:
                    struct.pack_into('<H', data, at + 9, ids['/beam/outputs'])
        assert '/beam/ghost' in ids

    bad = changed(tmp_path, good, redeclare)
    line = assert_refused(bad, settings, capsys, tmp_path, 'is declared for /beam/outputs and '
                          'again for /beam/ghost')
    assert line == assert_same_everywhere(bad, settings)['auto', 'stamp']


# -- 19.2: receive-time jumps ----------------------------------------------------------

def same_estimates(a, b):
    return a.stamps == b.stamps and all(np.array_equal(x, y) for x, y in zip(a.states, b.states))


@pytest.mark.timeout(120)
def test_a_receive_time_of_2_63_is_skipped_and_reported(tmp_path, settings, capsys):
    msgs = messages(settings, 0.2)
    k = 101                                           # an output in the middle
    assert msgs[k][0] == '/beam/outputs'
    (tmp_path / 'src').mkdir()
    ordinary = write_mcap(tmp_path / 'src' / 'ordinary.mcap', msgs)
    clean = write_mcap(tmp_path / 'src' / 'clean.mcap', msgs[:k] + msgs[k + 1:])
    msgs[k] = (msgs[k][0], (1 << 63) - 1, msgs[k][2])
    path = write_mcap(tmp_path / 'src' / 'jump.mcap', msgs)
    for reader, clock in PATHS:
        res = rp.replay(path, settings, reader=reader, clock=clock)
        if clock == 'receive':
            # skipped, as if it were not in the bag (rosbags reads it last: the same)
            assert res.rejected == {('outputs', 'receive_time_jump'): 1}, reader
            assert same_estimates(res, rp.replay(clean, settings, clock='receive'))
        else:
            # the stamp clock does not use receive times: the message is an ordinary one
            assert not res.rejected
            assert same_estimates(res, rp.replay(ordinary, settings))
    rc = main(['replay', path, '--modes', '8', '--clock', 'receive', '--quiet'])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert 'outputs.receive_time_jump 1' in out and 'skipped' in out, out


@pytest.mark.timeout(120)
def test_a_pause_of_a_year_costs_no_ticks(tmp_path, settings):
    """Stamps and receive times one year apart halfway (a paused recording)."""
    year = 365 * 86400 * codec.NS
    before = messages(settings, 0.1)
    after = messages(settings, 0.1, t0_ns=1000 * codec.NS + year)
    (tmp_path / 'src').mkdir()
    path = write_mcap(tmp_path / 'src' / 'pause.mcap', before + after)
    for reader in ('auto', 'rosbags'):
        res = rp.replay(path, settings, reader=reader, clock='receive')
        assert not res.rejected and res.counters['receive_time_jumps'] == 1
        assert res.outputs == 200 and len(res.stamps) > 180
        assert res.wall_seconds < 30


# -- 19.3 (continued): a file-compressed bag is decompressed capped, then checked ------

def write_compressed(path, msgs, mode):
    """Write a rosbag2 bag with rosbags' file or per-message zstd compression; return it."""
    write_rosbag2(path, msgs, mode)
    return Path(path)


@pytest.fixture
def own_tmp(tmp_path, monkeypatch):
    """Return a temporary directory of this test's own for `uncompressed` (checked empty)."""
    import tempfile
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp))
    return tmp


def test_a_file_compressed_bag_is_read_as_a_checked_one(tmp_path, settings, own_tmp):
    msgs = messages(settings, 0.2)
    plain = rp.replay(str(write_rosbag2(tmp_path / 'plain', msgs)), settings)
    bag = write_compressed(tmp_path / 'packed', msgs, 'file')
    assert list(bag.glob('*.zstd'))
    for reader, clock in PATHS:
        res = rp.replay(str(bag), settings, reader=reader, clock=clock)
        assert same_estimates(res, rp.replay(str(tmp_path / 'plain'), settings, reader=reader,
                                             clock=clock))
    assert rp.replay(str(bag), settings).one_pass and plain.one_pass  # the MCAP path
    assert not list(own_tmp.iterdir())


def test_a_file_compressed_bomb_is_refused_at_the_cap(tmp_path, settings, capsys,
                                                      monkeypatch, own_tmp):
    import zstandard
    bag = write_compressed(tmp_path / 'bomb', messages(settings, 0.1), 'file')
    packed = next(bag.glob('*.zstd'))
    comp = zstandard.ZstdCompressor().compressobj()
    packed.write_bytes(b''.join(comp.compress(bytes(8 << 20)) for _ in range(8))
                       + comp.flush())                          # 64 MiB of zeros
    monkeypatch.setattr(rd, 'MAX_FILE_BYTES', 1 << 20)
    assert_refused(bag, settings, capsys, tmp_path,
                   'decompresses to more than 1048576 bytes, the limit (MAX_FILE_BYTES)')
    assert not list(own_tmp.iterdir())


def test_per_message_compression_is_refused(tmp_path, settings, capsys):
    bag = write_compressed(tmp_path / 'messages', messages(settings, 0.1), 'message')
    assert_refused(bag, settings, capsys, tmp_path,
                   'compression_mode message is not supported')


def test_open_bag_refuses_what_replay_refuses(tmp_path, good, settings):
    """``play`` (and every other caller) opens bags with `open_bag`: the same checks."""
    def flip(data):
        off, _, n = first(data, 0x06)
        data[off + 9 + n - 30] ^= 0x04

    bad = changed(tmp_path, good, flip, crcs=False)
    with pytest.raises(BagError, match='chunk checksum mismatch'):
        with rd.open_bag(str(bad)):
            pass
    bag = write_compressed(tmp_path / 'packed', messages(settings, 0.1), 'file')
    with rd.open_bag(str(bag)) as reader:
        assert sum(1 for _ in reader.messages()) == 200
    with pytest.raises(BagError, match='compression_mode message is not supported'):
        with rd.open_bag(str(write_compressed(tmp_path / 'm', messages(settings, 0.1),
                                              'message'))):
            pass


# -- sqlite3 bags: what the database computes on reading is not in the file -------------

def write_sqlite_bag(path, msgs):
    """Write a rosbag2 directory of sqlite3 storage with rosbags; return its database."""
    return write_rosbag2(path, msgs, storage='sqlite3')


@pytest.mark.parametrize('trick', ['generated', 'view'])
def test_a_sqlite3_bag_that_computes_its_data_is_refused(tmp_path, settings, capsys, trick):
    """
    A 30 kB database whose ``data`` column is ``zeroblob(...)`` computed on each read.

    (With 900 MB per row, replay ran past 60 s at 1.8 GB.)  Or whose
    ``message_definitions`` is a view that never ends.  rosbag2 writes
    neither; both are refused before rosbags reads a row.
    """
    import sqlite3
    bag = tmp_path / 'sq'
    db = write_sqlite_bag(bag, messages(settings, 0.1))
    assert rp.replay(str(bag), settings).outputs == 100
    con = sqlite3.connect(db)
    if trick == 'generated':
        rows = con.execute('SELECT id, topic_id, timestamp FROM messages').fetchall()
        con.execute('DROP TABLE messages')
        con.execute('CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,'
                    ' timestamp INTEGER NOT NULL,'
                    ' data BLOB GENERATED ALWAYS AS (zeroblob(1 << 20)) VIRTUAL)')
        con.executemany('INSERT INTO messages(id, topic_id, timestamp) VALUES (?, ?, ?)',
                        rows)
        expect = 'a generated column'
    else:
        con.execute('DROP TABLE message_definitions')
        con.execute('CREATE VIEW message_definitions AS WITH RECURSIVE c(x) AS (SELECT 1 '
                    'UNION ALL SELECT x + 1 FROM c) SELECT x AS id, x AS topic_type, '
                    "'msg' AS encoding, '' AS encoded_message_definition, "
                    "'' AS type_description_hash FROM c")
        expect = 'a view'
    con.commit()
    con.close()
    assert os.path.getsize(db) < 100_000
    lines = {replay_line(bag, settings, 'auto', c) for c in ('stamp', 'receive')}
    assert len(lines) == 1 and expect in lines.pop(), lines
    out_csv = tmp_path / 'e.csv'
    assert main(['replay', str(bag), '--modes', '8', '--csv', str(out_csv), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and expect in err and not out_csv.exists(), err
    with pytest.raises(BagError, match=expect):
        with rd.open_bag(str(bag)):            # play's way in
            pass
