"""
The one-pass scan of MCAP files, and the checks every MCAP path makes first.

`mcap_blocks` walks a file's records and is where a hostile file is
refused, for every reader (`beam_observer.recorded.reader.check_mcap` runs
it before the mcap library or rosbags read a file): every length against
the file and the chunk, a chunk's declared and actual uncompressed size
against `MAX_CHUNK_BYTES` (decompressed as a stream, never past the cap),
every CRC that is present (a chunk's ``uncompressed_crc``, the data
section's ``data_section_crc``), and a channel id declared again for
another topic.  The mcap library does none of the size checks: it
decompresses a chunk in one call to the size the chunk declares (zstd) or
to whatever it expands to (lz4).

`mcap_batch` reads the messages of a regular bag at once (runs of repeated
records cut into rows with numpy): kept because the mcap library path
misses the replay goal, measured in the same run by bench/bench_replay.py
(bench/RESULTS.md, "Replay: the mcap library against the scan").  See
docs/replay.md.
"""

from dataclasses import dataclass
import io
import os
import struct
import zlib

import numpy as np

from beam_observer.recorded.errors import BagError, one_line

#: Largest uncompressed chunk accepted (bytes), declared or actual.  The package's
#: writers (rosbags, the recorder) write chunks of about 1 MiB, rosbag2 of 4 MiB;
#: a chunk above this is refused rather than decompressed (a 66 kB zstd chunk can
#: expand to gigabytes).
MAX_CHUNK_BYTES = 256 << 20

_MAGIC = b'\x89MCAP0\r\n'
_REC = struct.Struct('<BQ')
_MSG = struct.Struct('<HIQ')
_U64 = struct.Struct('<Q')
_U32 = struct.Struct('<I')
_CHUNK = struct.Struct('<QQQI')        # message start/end times, uncompressed size, crc
_DATA_END, _FOOTER = 0x0F, 0x02


def decompress(path, compression, data, size, limit=None):
    """
    Return a chunk's records: `data` decompressed as a stream, at most `size` bytes.

    Raises
    ------
    BagError
        `size` above the cap (`MAX_CHUNK_BYTES`), a compression other than
        zstd, lz4 or none, data that expands past `size` or stops short of it,
        or data that does not decompress.

    """
    limit = MAX_CHUNK_BYTES if limit is None else limit
    if size > limit:
        raise BagError(f'{path}: a chunk declares {size} bytes uncompressed, more than the '
                       f'limit of {limit} bytes (MAX_CHUNK_BYTES); nothing written')
    try:
        if compression == '':
            out = bytes(data)
        elif compression == 'zstd':
            import zstandard
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as reader:
                out = reader.read(size + 1)
        elif compression == 'lz4':
            import lz4.frame
            out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
        else:
            raise BagError(f'{path}: MCAP chunk compression {one_line(compression, 40)!r} is '
                           'not supported (zstd, lz4 or none)')
    except BagError:
        raise
    except Exception as err:                 # zstandard.ZstdError, RuntimeError (lz4)
        raise BagError(f'{path}: a chunk does not decompress ({type(err).__name__}: '
                       f'{one_line(err)}); nothing written') from None
    if len(out) != size:
        raise BagError(f'{path}: a chunk expands to {"more than " if len(out) > size else ""}'
                       f'{len(out)} bytes, not the {size} it declares; nothing written')
    return out


def _string(buf, off):
    (n,) = _U32.unpack_from(buf, off)
    if off + 4 + n > len(buf):
        raise BagError('a string runs past its record')
    return bytes(buf[off + 4:off + 4 + n]).decode('utf-8', 'replace'), off + 4 + n


class _Channels:
    """The channels of one file: id -> topic; a redeclaration for another topic is an error."""

    def __init__(self, path, topics):
        self.path, self.topics = path, topics
        self.seen, self.wanted = {}, {}

    def add(self, buf, off):
        cid = struct.unpack_from('<H', buf, off)[0]
        topic, _ = _string(buf, off + 4)
        old = self.seen.setdefault(cid, topic)
        if old != topic:
            raise BagError(f'{self.path}: channel {cid} is declared for {one_line(old, 80)} '
                           f'and again for {one_line(topic, 80)}; nothing written')
        if topic in self.topics:
            self.wanted[cid] = topic

    def undeclared(self, cid):
        """Return the error of a message on channel `cid`, never declared before it."""
        return BagError(f'{self.path}: a message on channel {cid}, which no channel record '
                        'declared before it; nothing written')


def mcap_blocks(files, topics):
    """
    Yield ``(path, channels, data)``: runs of MCAP records that may hold messages on `topics`.

    `data` is a chunk's records (decompressed, `decompress`) or one message
    record outside chunks; ``channels.wanted`` maps the channel ids seen so
    far on `topics` to the topic, and scanning `data` (`block_messages`)
    adds the channels it declares.

    Raises
    ------
    BagError
        Not an MCAP file; a record longer than what is left of the file (cut
        short, or a length such as 2^63); a chunk's records longer than the
        chunk; a chunk or data-section CRC that does not match; no data end
        record; a channel id redeclared (`_Channels`); `decompress`'s errors.

    """
    topics = set(topics)
    for path in files:
        size = os.path.getsize(path)
        channels = _Channels(path, topics)
        with open(path, 'rb') as fh:
            head = fh.read(8)
            if head != _MAGIC:
                raise BagError(f'{path}: not an MCAP file')
            crc = zlib.crc32(head)
            while True:
                head = fh.read(9)
                if len(head) < 9:
                    raise BagError(f'{path}: cut short (no data end record); nothing written')
                op, length = _REC.unpack(head)
                left = size - fh.tell()
                if length > left:
                    raise BagError(f'{path}: a record declares {length} bytes, {left} are left '
                                   'in the file (cut short or corrupt); nothing written')
                body = fh.read(length)
                if op == _DATA_END:
                    stored = _U32.unpack_from(body, 0)[0] if length >= 4 else 0
                    if stored and stored != crc:
                        raise BagError(f'{path}: data section checksum mismatch (stored '
                                       f'{stored:#010x}, computed {crc:#010x}); nothing '
                                       'written')
                    break
                if op == _FOOTER:
                    break
                crc = zlib.crc32(body, zlib.crc32(head, crc))
                if op == 0x04:
                    channels.add(body, 0)
                elif op == 0x05:
                    yield path, channels, head + body
                elif op == 0x06:
                    yield path, channels, _chunk_records(path, body)


def _chunk_records(path, body):
    """Return the checked, decompressed records of a chunk record's `body`."""
    if len(body) < _CHUNK.size + 4:
        raise BagError(f'{path}: a chunk record is too short; nothing written')
    _, _, size, stored = _CHUNK.unpack_from(body, 0)
    comp, off = _string(body, _CHUNK.size)
    if off + 8 > len(body):
        raise BagError(f'{path}: a chunk record is too short; nothing written')
    (n,) = _U64.unpack_from(body, off)
    if n > len(body) - off - 8:
        raise BagError(f'{path}: a chunk declares {n} bytes of records, it holds '
                       f'{len(body) - off - 8}; nothing written')
    data = decompress(path, comp, body[off + 8:off + 8 + n], size)
    if stored and zlib.crc32(data) != stored:
        raise BagError(f'{path}: chunk checksum mismatch (stored {stored:#010x}, computed '
                       f'{zlib.crc32(data):#010x}); nothing written')
    return data


def block_messages(path, channels, data, off=0):
    """Yield ``(topic, log_time_ns, start, stop)`` of the wanted messages in `data` from `off`."""
    wanted = channels.wanted
    end = len(data)
    while off < end:
        if off + 9 > end:
            raise BagError(f'{path}: a chunk is damaged; nothing written')
        op, length = _REC.unpack_from(data, off)
        start, off = off + 9, off + 9 + length
        if off > end:
            raise BagError(f'{path}: a chunk is damaged; nothing written')
        if op == 0x05:
            if length < 22:
                raise BagError(f'{path}: a message record is too short; nothing written')
            cid, _, log_time = _MSG.unpack_from(data, start)
            if cid in wanted:
                yield wanted[cid], log_time, start + 22, off
            elif cid not in channels.seen:
                raise channels.undeclared(cid)
        elif op == 0x04:
            channels.add(data, start)


def mcap_messages(files, topics):
    """
    Yield ``(topic, log_time_ns, raw)`` of the messages on `topics`, in file order.

    The scan of `mcap_blocks` record by record (the reference of
    `mcap_batch` in the tests).
    """
    topics = set(topics)
    for path, channels, data in mcap_blocks(files, topics):
        for topic, log_time, start, stop in block_messages(path, channels, data):
            yield topic, log_time, data[start:stop]


_SCAN_MIN = 8         # periods of records a vectorised run must cover (`_periodic_run`)


def _strided(arr, start, count, step, size):
    """Return the `count` rows of `size` bytes of `arr` at ``start + k * step`` (a view)."""
    return np.lib.stride_tricks.as_strided(arr[start:], shape=(count, size),
                                           strides=(step, 1), writeable=False)


def _ints(arr, start, count, step, size, dtype):
    """Return the little-endian integers of `size` bytes at ``start + k * step`` in `arr`."""
    return np.ascontiguousarray(_strided(arr, start, count, step, size)).view(dtype)[:, 0]


def _periodic_run(data, arr, off):
    """
    Find message records that repeat with a period from `off`, checked at once.

    A recorder writes the same messages in the same order at every sample, so
    a chunk is a repetition of a few records of fixed lengths.  The first
    records give the period (up to 4 records of distinct channels); every
    repetition is then checked on the bytes (opcode, length, channel id) with
    numpy, and the run ends at the first repetition that differs.

    Returns
    -------
    (int, int, list) or None
        ``(repetitions, period_bytes, [(channel, offset in the period,
        record length), ...])``, or None when there is no run of at least
        `_SCAN_MIN` repetitions (then scan record by record).

    """
    end = len(data)
    recs, o = [], off
    while len(recs) < 8 and o + 9 + 22 <= end:
        op, length = _REC.unpack_from(data, o)
        if op != 0x05 or length < 22 or o + 9 + length > end:
            break
        recs.append((struct.unpack_from('<H', data, o + 9)[0], o - off, length))
        o += 9 + length
    for period in range(1, min(4, len(recs) // 2) + 1):
        first, second = recs[:period], recs[period:2 * period]
        if [(c, n) for c, _, n in first] != [(c, n) for c, _, n in second] \
                or len({c for c, _, _ in first}) < period:
            continue
        size = sum(9 + n for _, _, n in first)
        count = (end - off) // size
        if count < _SCAN_MIN:
            return None
        ok = np.ones(count, dtype=bool)
        for cid, inner, length in first:
            at = off + inner
            ok &= (_strided(arr, at, count, size, 1)[:, 0] == 0x05) \
                & (_ints(arr, at + 1, count, size, 8, '<u8') == length) \
                & (_ints(arr, at + 9, count, size, 2, '<u2') == cid)
        good = count if ok.all() else int(np.argmin(ok))
        return (good, size, first) if good >= _SCAN_MIN else None
    return None


class _Collector:
    """The wanted messages of a bag by kind, as blocks of equal-length rows (`mcap_batch`)."""

    def __init__(self, kinds):
        self.kinds = kinds
        self.blocks = {k: [] for k in kinds}       # (n, length) uint8 arrays, in file order
        self.loose = {k: [] for k in kinds}        # single messages not yet in a block
        self.codes, self.loose_codes = [], []
        self.count = 0
        self.first = self.last = None

    def one(self, kind, log_time, raw):
        self.loose[kind].append(raw)
        self.loose_codes.append(self.kinds.index(kind))
        self.count += 1
        if self.first is None:
            self.first = log_time
        self.last = log_time

    def _settle(self):
        for kind, raws in self.loose.items():
            if raws:
                size = len(raws[0])
                if any(len(r) != size for r in raws):
                    self.blocks[kind].append(None)        # lengths differ: not one layout
                else:
                    self.blocks[kind].append(np.frombuffer(b''.join(raws), dtype=np.uint8)
                                             .reshape(len(raws), size))
                raws.clear()
        if self.loose_codes:
            self.codes.append(np.array(self.loose_codes, dtype=np.int8))
            self.loose_codes.clear()

    def run(self, arr, count, step, columns, times):
        """
        Add `count` repetitions of a run: `columns` ``[(kind, body offset, length)]``.

        The records of a column start every `step` bytes; `times` the receive
        times of the first and last message.
        """
        self._settle()
        for kind, body, length in columns:     # views of the chunk (copied once, by `rows`)
            self.blocks[kind].append(_strided(arr, body + 22, count, step, length - 22))
        self.codes.append(np.tile(np.array([self.kinds.index(k) for k, _, _ in columns],
                                           dtype=np.int8), count))
        self.count += count * len(columns)
        if self.first is None:
            self.first = times[0]
        self.last = times[1]

    def rows(self, kind):
        """Return all messages of `kind` as one ``(n, length)`` block, or None (lengths differ)."""
        self._settle()
        blocks = self.blocks[kind]
        if not blocks or any(b is None or b.shape[1] != blocks[0].shape[1] for b in blocks):
            return None
        return blocks[0] if len(blocks) == 1 else np.concatenate(blocks)


def mcap_batch(files, kind_of, total, progress=None):
    """
    Read the messages of `kind_of`'s topics at once: `Batch` of blocks by kind.

    The same records as `mcap_messages`, in the same order, but a run of
    records that repeats (`_periodic_run`) is cut into rows with numpy
    instead of record by record.

    Raises
    ------
    BagError
        As `mcap_messages`.

    """
    kinds = sorted(set(kind_of.values()))
    out = _Collector(kinds)
    topics = set(kind_of)
    for path, channels, data in mcap_blocks(files, topics):
        wanted = channels.wanted
        arr = np.frombuffer(data, dtype=np.uint8)
        off, end = 0, len(data)
        retry = 0 if len(data) > 4096 else end       # small blocks: record by record
        while off < end:
            found = None
            if off >= retry:
                found = _periodic_run(data, arr, off)
                if found is None:
                    retry = off + 64 * 32             # a few dozen records before trying again
            if found is not None:
                count, size, first = found
                for cid, _, _ in first:
                    if cid not in channels.seen:
                        raise channels.undeclared(cid)
                columns = [(kind_of[wanted[cid]], off + inner + 9, length)
                           for cid, inner, length in first if cid in wanted]
                if columns:
                    t0 = _U64.unpack_from(data, columns[0][1] + 6)[0]       # log_time
                    t1 = _U64.unpack_from(data, columns[-1][1] + (count - 1) * size + 6)[0]
                    out.run(arr, count, size, columns, (t0, t1))
                off += count * size
                continue
            # record by record up to the next message record that may start a run
            if off + 9 > end:
                raise BagError(f'{path}: a chunk is damaged; nothing written')
            op, length = _REC.unpack_from(data, off)
            stop = off + 9 + length
            if stop > end:
                raise BagError(f'{path}: a chunk is damaged; nothing written')
            record = data[off:stop]
            for topic, log_time, start, fin in block_messages(path, channels, record):
                out.one(kind_of[topic], log_time, record[start:fin])
            off = stop
        if progress is not None:
            progress(min(1.0, out.count / total))
    rows = {k: out.rows(k) for k in kinds}          # (settles the loose messages)
    codes = np.concatenate(out.codes) if out.codes else np.zeros(0, dtype=np.int8)
    return Batch(rows, {k: np.flatnonzero(codes == i) for i, k in enumerate(kinds)},
                  out.count, out.first, out.last)


@dataclass
class Batch:
    """The messages of a bag in receive order, grouped by kind (`mcap_batch`)."""

    rows: dict            # kind -> (n, length) uint8 block of its messages, or None (irregular)
    order: dict           # kind -> their positions in the receive order of all messages
    count: int = 0
    first: int = None     # receive times (ns) of the first and last message
    last: int = None


