"""
The one-pass scan of MCAP files, and the checks every MCAP path makes first.

`mcap_blocks` walks a file's records and is where a hostile file is
refused, for every reader (`beam_observer.recorded.reader.check_mcap` runs
it before the mcap library or rosbags read a file): every length against
the file and the chunk, a chunk's declared and actual uncompressed size
against `MAX_CHUNK_BYTES` (decompressed as a stream, never past the cap),
every CRC that is present (chunk, data section, attachment, summary),
the records inside every chunk (a channel or schema id declared again
otherwise, a message on no channel or outside its chunk's times), and the
summary's chunk indexes against the chunks (what rosbags follows).  The
mcap library does none of the size checks: it decompresses a chunk in one
call to the size the chunk declares (zstd) or to whatever it expands to
(lz4).

`mcap_batch` reads the messages of a regular bag at once (runs of repeated
records cut into rows with numpy): kept for the one-pass replay because the
mcap library path costs 2.4x as much there and misses the replay goal,
measured in the same run by bench/bench_replay.py (bench/RESULTS.md, "7
(issue 20.1)").  See docs/replay.md.
"""

from dataclasses import dataclass
import io
import os
import struct
import zlib

from beam_observer.recorded.errors import BagError, one_line
import numpy as np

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
    if len(out) > size:
        raise BagError(f'{path}: a chunk expands to more than the {size} bytes it declares '
                       '(decompression stopped there); nothing written')
    if len(out) < size:
        raise BagError(f'{path}: a chunk expands to {len(out)} bytes, not the {size} it '
                       'declares; nothing written')
    return out


def _string(buf, off):
    (n,) = _U32.unpack_from(buf, off)
    if off + 4 + n > len(buf):
        raise BagError('a string runs past its record')
    return bytes(buf[off + 4:off + 4 + n]).decode('utf-8', 'replace'), off + 4 + n


class _Channels:
    """
    The channels of one file: id -> topic.

    A channel (or schema) id declared again with other contents is an error
    (the MCAP specification: records sharing an id must be identical);
    rosbags keeps the first declaration, the mcap library the last.
    """

    def __init__(self, path, topics):
        self.path, self.topics = path, topics
        self.seen, self.wanted = {}, {}
        self.bodies, self.schemas = {}, {}

    def add(self, buf, off, stop=None):
        """Take the channel record at `off` of `buf` (ending at `stop`, else the end)."""
        stop = len(buf) if stop is None else stop
        cid = struct.unpack_from('<H', buf, off)[0]
        topic, end = _string(buf, off + 4)
        _, end = _string(buf, end)                     # message encoding
        (n,) = _U32.unpack_from(buf, end)              # metadata map
        if end + 4 + n > stop:
            raise BagError(f'{self.path}: a channel record is damaged; nothing written')
        body = bytes(buf[off:end + 4 + n])
        old = self.bodies.setdefault(cid, body)
        if old != body:
            raise BagError(f'{self.path}: channel {cid} is declared for '
                           f'{one_line(self.seen[cid], 80)} and again '
                           + (f'for {one_line(topic, 80)}' if topic != self.seen[cid]
                              else 'with other contents') + '; nothing written')
        self.seen[cid] = topic
        if topic in self.topics:
            self.wanted[cid] = topic

    def schema(self, body):
        """Take a schema record's `body`."""
        if len(body) < 2:
            raise BagError(f'{self.path}: a schema record is damaged; nothing written')
        sid = struct.unpack_from('<H', body, 0)[0]
        old = self.schemas.setdefault(sid, bytes(body))
        if old != body:
            raise BagError(f'{self.path}: schema {sid} is declared twice with other '
                           'contents; nothing written')

    def undeclared(self, cid):
        """Return the error of a message on channel `cid`, never declared before it."""
        return BagError(f'{self.path}: a message on channel {cid}, which no channel record '
                        'declared before it; nothing written')


def mcap_blocks(files, topics, totals=None, inner=True):
    """
    Yield ``(path, channels, data)``: runs of MCAP records that may hold messages on `topics`.

    `data` is a chunk's records (decompressed, `decompress`) or one message
    record outside chunks; ``channels.wanted`` maps the channel ids seen so
    far on `topics` to the topic, and scanning `data` (`block_messages`)
    adds the channels it declares.  After the data section the summary is
    walked too (`_check_summary`).  `totals`, a dict, gets ``'bytes'``: the
    records' size once decompressed, summed over `files`.  `inner` (the
    default): also walk the records inside each block before yielding it
    (`_walk`: the channel and schema records, a message on an undeclared
    channel or outside its chunk's time range) and check the summary's
    chunk indexes against what the chunks and their message indexes hold
    (what rosbags follows); False only for a caller that needs the blocks
    and none of that.

    Raises
    ------
    BagError
        Not an MCAP file; a record longer than what is left of the file (cut
        short, or a length such as 2^63); a chunk's records longer than the
        chunk; a record beyond the cap (`MAX_CHUNK_BYTES`); a chunk,
        attachment, data-section or summary CRC that does not match; no data
        end record; a channel or schema id redeclared otherwise
        (`_Channels`); `decompress`'s errors; `_check_summary`'s.

    """
    topics = set(topics)
    totals = {} if totals is None else totals
    totals.setdefault('bytes', 0)
    limit = MAX_CHUNK_BYTES
    for path in files:
        size = os.path.getsize(path)
        channels = _Channels(path, topics)
        chunks = {}                       # offset -> facts of each chunk record (`_Chunk`)
        indexes = {}                      # offset -> (channel, entries) of message indexes
        with open(path, 'rb') as fh:
            head = fh.read(8)
            if head != _MAGIC:
                raise BagError(f'{path}: not an MCAP file')
            crc = zlib.crc32(head)
            while True:
                at, head, op, length = _record_head(fh, path, size, '(no data end record)')
                if op not in (0x04, 0x05, 0x06, _DATA_END, _FOOTER, 0x03) \
                        and length > _PIECE:
                    crc = _skip(fh, length, zlib.crc32(head, crc), path, op)  # streamed
                    continue
                if length > limit + limit // 8 + _PIECE:
                    raise BagError(f'{path}: a record of {length} bytes, more than the limit '
                                   f'of {limit} bytes (MAX_CHUNK_BYTES); nothing written')
                body = fh.read(length)
                if op == _DATA_END:
                    stored = _U32.unpack_from(body, 0)[0] if length >= 4 else 0
                    if stored and stored != crc:
                        raise BagError(f'{path}: data section checksum mismatch (stored '
                                       f'{stored:#010x}, computed {crc:#010x}); nothing '
                                       'written')
                    _check_summary(path, fh, size, chunks, indexes if inner else None)
                    break
                if op == _FOOTER:
                    break
                crc = zlib.crc32(body, zlib.crc32(head, crc))
                if op == 0x03:
                    channels.schema(body)
                elif op == 0x04:
                    channels.add(body, 0)
                elif op == 0x05:
                    totals['bytes'] += 9 + length
                    if inner:
                        _walk(path, channels, head + body)
                    yield path, channels, head + body
                elif op == 0x06:
                    chunk = chunks[at] = _chunk_facts(path, body, 9 + length)
                    data = _chunk_records(path, body)
                    totals['bytes'] += len(data)
                    if inner:
                        chunk.counts = _walk(path, channels, data, chunk.times)
                    yield path, channels, data
                elif op == 0x07:
                    if length < 6 or (length - 6) % 16 \
                            or _U32.unpack_from(body, 2)[0] != length - 6:
                        raise BagError(f'{path}: a message index record is damaged; nothing '
                                       'written')
                    indexes[at] = (struct.unpack_from('<H', body)[0], (length - 6) // 16)
                elif op == 0x09:
                    _check_attachment(path, body)


_PIECE = 1 << 20      # records other than chunks and messages are read in pieces this long


def _record_head(fh, path, size, missing, what='', cap=None):
    """
    Read the 9-byte head of the record at ``fh.tell()``: ``(at, head, opcode, length)``.

    Raises
    ------
    BagError
        Fewer than 9 bytes left (``cut short`` `missing`); a length longer
        than what is left of the file (``a`` `what` ``record declares``), or
        than `cap`.

    """
    at = fh.tell()
    head = fh.read(9)
    if len(head) < 9:
        raise BagError(f'{path}: cut short {missing}; nothing written')
    op, length = _REC.unpack(head)
    left = size - at - 9
    if length > left or cap is not None and length > cap:
        raise BagError(f'{path}: a {what}record declares {length} bytes, {left} are left in '
                       'the file (cut short or corrupt); nothing written')
    return at, head, op, length


def _skip(fh, length, crc, path, op):
    """Read a long record of no interest in pieces, for the data-section CRC only."""
    if op == 0x09:                 # an attachment holds its own CRC: check it
        body = fh.read(length)
        _check_attachment(path, body)
        return zlib.crc32(body, crc)
    while length:
        piece = fh.read(min(length, _PIECE))
        crc = zlib.crc32(piece, crc)
        length -= len(piece)
    return crc


def _check_attachment(path, body):
    """Refuse an attachment whose CRC is present and does not match."""
    try:
        off = 16
        for _ in range(2):               # name, media type
            _, off = _string(body, off)
        (n,) = _U64.unpack_from(body, off)
        if off + 8 + n + 4 > len(body):
            raise BagError('short')
        (stored,) = _U32.unpack_from(body, off + 8 + n)
    except (BagError, struct.error):
        raise BagError(f'{path}: an attachment record is damaged; nothing written') from None
    if stored and zlib.crc32(body[:off + 8 + n]) != stored:
        raise BagError(f'{path}: attachment checksum mismatch; nothing written')


def _check_summary(path, fh, size, chunks, indexes=None):
    """
    Walk the summary after the data end record: lengths, chunk indexes, the summary CRC.

    Every record's length must fit the file; every chunk index must be what
    the chunk record it points at says and holds (`_check_chunk_index`: so
    that a reader following the index reads what the walk checked); the footer must
    end the file (where the seeking readers look for it), and its CRC, when
    present, must match.  Nothing after the data end record (a file cut
    there): nothing to check, the seeking readers refuse it.
    """
    start = fh.tell()
    if start == size:
        return
    crc = 0
    while True:
        at, head, op, length = _record_head(fh, path, size, 'in the summary (no footer)',
                                            'summary ', MAX_CHUNK_BYTES)
        body = fh.read(length)
        if op == _FOOTER:
            if length != 20 or at + 9 + 20 + 8 != size or fh.read(8) != _MAGIC:
                raise BagError(f'{path}: the footer is damaged or not at the end of the '
                               'file; nothing written')
            summary_start, _, stored = struct.unpack('<QQI', body)
            crc = zlib.crc32(head + body[:16], crc)
            if summary_start not in (0, start):
                raise BagError(f'{path}: the footer points at {summary_start}, not at the '
                               f'summary ({start}); nothing written')
            if stored and summary_start and stored != crc:
                raise BagError(f'{path}: summary checksum mismatch (stored {stored:#010x}, '
                               f'computed {crc:#010x}); nothing written')
            return
        crc = zlib.crc32(body, zlib.crc32(head, crc))
        if op == 0x08:
            _check_chunk_index(path, body, chunks, indexes)


@dataclass
class _Chunk:
    """What a chunk record says of itself, and what it holds (`counts`, from `_walk`)."""

    length: int                   # of the whole record
    times: tuple                  # (message_start_time, message_end_time)
    uncompressed: int
    compression: str
    compressed: int
    counts: dict = None           # channel -> messages


def _chunk_facts(path, body, length):
    """Return the `_Chunk` of a chunk record's `body` (`_chunk_records` checks the rest)."""
    if len(body) < _CHUNK.size + 12:
        raise BagError(f'{path}: a chunk record is too short; nothing written')
    t0, t1, size, _ = _CHUNK.unpack_from(body, 0)
    comp, off = _string(body, _CHUNK.size)
    (n,) = _U64.unpack_from(body, off) if off + 8 <= len(body) else (None,)
    return _Chunk(length, (t0, t1), size, comp, n)


def _check_chunk_index(path, body, chunks, indexes):
    """
    Refuse a chunk index that is not what the chunk it points at says and holds.

    rosbags follows the index: it reads the chunk at its offset with the
    index's sizes and compression, keeps the messages within the index's
    times and skips a chunk whose message indexes list none of the wanted
    channels.  So the index must agree with the chunk record (offset,
    length, times, sizes, compression) and, when `indexes` is given (the
    chunk's records were walked), its message indexes must be the chunk's:
    each a message index record of that channel, with one entry per message
    of the channel in the chunk.
    """
    try:
        t0, t1, offset, length = struct.unpack_from('<QQQQ', body, 0)
        (n,) = _U32.unpack_from(body, 32)
        pairs = [struct.unpack_from('<HQ', body, 36 + 10 * k) for k in range(n // 10)]
        off = 36 + n
        (index_length,) = _U64.unpack_from(body, off)
        comp, off = _string(body, off + 8)
        compressed, uncompressed = struct.unpack_from('<QQ', body, off)
    except (struct.error, BagError):
        raise BagError(f'{path}: a chunk index record is damaged; nothing written') from None
    chunk = chunks.get(offset)
    if chunk is None or chunk.length != length:
        raise BagError(f'{path}: a chunk index points at {offset} ({length} bytes), where the '
                       'data section has no such chunk; nothing written')
    if (t0, t1) != chunk.times or comp != chunk.compression \
            or compressed != chunk.compressed or uncompressed != chunk.uncompressed:
        raise BagError(f'{path}: the chunk index of the chunk at {offset} does not match the '
                       'chunk (times, sizes or compression); nothing written')
    if indexes is None or chunk.counts is None:
        return
    listed = {}
    for cid, at in pairs:
        entry = indexes.get(at)
        if entry is None or entry[0] != cid:
            raise BagError(f'{path}: the chunk index of the chunk at {offset} points at no '
                           f'message index of channel {cid}; nothing written')
        listed[cid] = entry[1]
    held = {cid: k for cid, k in chunk.counts.items() if k}
    if {cid: k for cid, k in listed.items() if k} != held:
        raise BagError(f'{path}: the message indexes of the chunk at {offset} do not list its '
                       f'messages (listed {one_line(listed, 80)}, held {one_line(held, 80)}): '
                       'a reader that follows them would miss some; nothing written')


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


def _walk(path, channels, data, times=(0, (1 << 64) - 1)):
    """
    Walk the records of a block for their checks alone; return messages per channel.

    A record that runs past the block, a channel or schema record declared
    again otherwise (`_Channels`), a message on a channel not declared
    before it, or with a log time outside the chunk's `times`, is refused.
    """
    counts = {}
    end, off = len(data), 0
    msg = _MSG.unpack_from
    t0, t1 = times
    arr = np.frombuffer(data, dtype=np.uint8)
    retry = 0 if end > 4096 else end              # small blocks: record by record
    while off < end:
        if off >= retry:                          # a run of repeated records at once
            found = _periodic_run(data, arr, off)
            if found is None:
                retry = off + 64 * 32
            else:
                count, size, first = found
                for cid, inner, _ in first:
                    if cid not in channels.seen:
                        raise channels.undeclared(cid)
                    logged = _ints(arr, off + inner + 15, count, size, 8, '<u8')
                    if logged.min() < t0 or logged.max() > t1:
                        raise BagError(f'{path}: a message logged outside the time range '
                                       f'its chunk declares ({t0} .. {t1}); nothing written')
                    counts[cid] = counts.get(cid, 0) + count
                off += count * size
                continue
        op, start, off = _record(path, channels, data, off, end)
        if op == 0x05:
            cid, _, log_time = msg(data, start)
            if cid not in channels.seen:
                raise channels.undeclared(cid)
            if not t0 <= log_time <= t1:
                raise BagError(f'{path}: a message logged at {log_time} in a chunk that '
                               f'declares {t0} .. {t1}; nothing written')
            counts[cid] = counts.get(cid, 0) + 1
    return counts


def _record(path, channels, data, off, end):
    """
    Return ``(op, start, stop)`` of the record at `off` of a block, checked.

    A record that runs past `end`, or a message record shorter than its
    header, is refused; a channel or schema record is given to `channels`
    (`_Channels.add`, `_Channels.schema`).  The body is ``data[start:stop]``.
    """
    if off + 9 > end:
        raise BagError(f'{path}: a chunk is damaged; nothing written')
    op, length = _REC.unpack_from(data, off)
    start, stop = off + 9, off + 9 + length
    if stop > end:
        raise BagError(f'{path}: a chunk is damaged; nothing written')
    if op == 0x05:
        if length < 22:
            raise BagError(f'{path}: a message record is too short; nothing written')
    elif op == 0x04:
        channels.add(data, start, stop)
    elif op == 0x03:
        channels.schema(data[start:stop])
    return op, start, stop


def block_messages(path, channels, data, off=0):
    """Yield ``(topic, log_time_ns, start, stop)`` of the wanted messages in `data` from `off`."""
    wanted = channels.wanted
    end = len(data)
    while off < end:
        op, start, off = _record(path, channels, data, off, end)
        if op == 0x05:
            cid, _, log_time = _MSG.unpack_from(data, start)
            if cid in wanted:
                yield wanted[cid], log_time, start + 22, off
            elif cid not in channels.seen:
                raise channels.undeclared(cid)


def mcap_messages(files, topics):
    """
    Yield ``(topic, log_time_ns, raw)`` of the messages on `topics`, in file order.

    The scan of `mcap_blocks` record by record (the reference of
    `mcap_batch` in the tests).
    """
    topics = set(topics)
    for path, channels, data in mcap_blocks(files, topics, inner=False):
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
    for path, channels, data in mcap_blocks(files, topics, inner=False):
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
