"""
Recovering a bag whose end is missing (``beam-observer recover BAG``).

What ``mcap recover`` and ``ros2 bag reindex`` do, in place: each MCAP file
of the bag is read record by record from its start; the first record that
is cut short, overruns the file or does not decode (a chunk whose
decompression, CRC or inner records fail) ends the good part.  The file is
cut back to it and closed as the MCAP writer closes it: the message indexes
of the last chunk (when they are missing), a ``rosbag2`` metadata record,
the data end, the summary (schemas, channels, statistics, chunk and
metadata indexes, summary offsets), the footer and the closing magic.  Then
``metadata.yaml`` is written again from what the files hold.  A file that
ends with a valid footer is left as it is.  Only the records after the good
part are lost: with `beam_observer.recorded.writer.BagWriter`, the chunk
that was open when the recorder died (at most
`~beam_observer.recorded.writer.CHUNK_SECONDS` of data).
"""

from dataclasses import dataclass, field
import io
import os
from pathlib import Path
import re
import struct
import zlib

from beam_observer.recorded.errors import BagError, one_line
from beam_observer.recorded.metadata import bag_metadata, dump_metadata, write_metadata
from beam_observer.recorded.scan import decompress

MAGIC = b'\x89MCAP0\r\n'
MAX_CHUNK = 256 << 20        # the largest chunk (uncompressed) recovery decodes
_HEAD = struct.Struct('<BQ')
_OP = {'header': 0x01, 'footer': 0x02, 'schema': 0x03, 'channel': 0x04, 'message': 0x05,
       'chunk': 0x06, 'message_index': 0x07, 'chunk_index': 0x08, 'attachment': 0x09,
       'metadata': 0x0C, 'data_end': 0x0F}


@dataclass
class FileReport:
    """What `recover_file` found and did in one MCAP file."""

    path: str
    messages: int = 0
    chunks: int = 0
    complete: bool = False          # it had a valid footer: left as it was
    cut_bytes: int = 0              # bytes after the good part, dropped
    topics: list = field(default_factory=list)


@dataclass
class Report:
    """What `recover` did to a bag."""

    path: str
    files: list
    metadata_written: bool = False

    @property
    def messages(self):
        """Messages in the recovered bag."""
        return sum(f.messages for f in self.files)

    def line(self):
        """One line for the user."""
        cut = sum(f.cut_bytes for f in self.files)
        if all(f.complete for f in self.files):
            return (f'{self.path}: complete already, {self.messages} messages'
                    + ('; metadata.yaml written' if self.metadata_written else
                       ': nothing changed'))
        topics = len({t['name'] for f in self.files for t in f.topics})
        chunks = sum(f.chunks for f in self.files)
        return (f'recovered {self.path}: {self.messages} messages on {topics} '
                f'topic{"s" if topics != 1 else ""} in {chunks} chunk{"s" if chunks != 1 else ""}'
                + (f' ({cut} bytes of an unfinished end dropped)' if cut else ''))


#: The records `_scan` reads whole (bounded by about `MAX_CHUNK`); the others are skipped.
_DECODED = frozenset({_OP['schema'], _OP['channel'], _OP['message'], _OP['chunk'],
                      _OP['metadata']})


class _Bad(Exception):
    """The record at hand ends the good part (the reason, for a record with data after it)."""

    def __init__(self, reason='it does not decode'):
        super().__init__(reason)


def _chunk_records(body):
    """Decode a chunk record's body: (start, end, compression, sizes, inner records)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    except Exception:
        raise _Bad() from None
    try:                 # as a stream, never past the size declared nor past MAX_CHUNK
        data = decompress('the chunk', chunk.compression, chunk.data, chunk.uncompressed_size,
                          MAX_CHUNK)
    except BagError as err:
        raise _Bad(str(err).replace('; nothing written', '')) from None
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Bad('its CRC does not match its records')
    inner, off = [], 0
    while off < len(data):
        if off + 9 > len(data):
            raise _Bad()
        op, length = _HEAD.unpack_from(data, off)
        if off + 9 + length > len(data):
            raise _Bad()
        inner.append((op, off, data[off + 9:off + 9 + length]))
        off += 9 + length
    return chunk, inner


class _Scan:
    """The good part of one MCAP file, read record by record."""

    def __init__(self):
        self.schemas, self.channels = {}, {}
        self.counts, self.starts, self.ends = {}, {}, {}
        self.chunk_indexes, self.metadata_indexes = [], []
        self.good = len(MAGIC)
        self.last_indexes = None      # (ChunkIndex, {channel: [(time, offset)]}) of the last
        self.custom_data = None

    def message(self, body):
        if len(body) < 14:
            raise _Bad()
        cid, _, log_time = struct.unpack_from('<HIQ', body)
        if cid not in self.channels:
            raise _Bad()
        self.counts[cid] = self.counts.get(cid, 0) + 1
        self.starts[cid] = min(self.starts.get(cid, log_time), log_time)
        self.ends[cid] = max(self.ends.get(cid, log_time), log_time)
        return cid, log_time

    def define(self, op, body):
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema
        try:
            if op == _OP['schema']:
                schema = Schema.read(ReadDataStream(io.BytesIO(body)))
                self.schemas[schema.id] = schema
            else:
                channel = Channel.read(ReadDataStream(io.BytesIO(body)))
                self.channels[channel.id] = channel
        except Exception:
            raise _Bad() from None

    def record(self, op, off, body):
        from mcap.data_stream import ReadDataStream
        from mcap.records import ChunkIndex, Metadata, MetadataIndex
        if op in (_OP['schema'], _OP['channel']):
            self.define(op, body)
        elif op == _OP['message']:
            self.message(body)
        elif op == _OP['chunk']:
            chunk, inner = _chunk_records(body)
            counts, starts, ends = dict(self.counts), dict(self.starts), dict(self.ends)
            indexes = {}
            try:
                for iop, ioff, ibody in inner:
                    if iop in (_OP['schema'], _OP['channel']):
                        self.define(iop, ibody)
                    elif iop == _OP['message']:
                        cid, t = self.message(ibody)
                        indexes.setdefault(cid, []).append((t, ioff))
            except _Bad:
                self.counts, self.starts, self.ends = counts, starts, ends
                raise
            index = ChunkIndex(message_start_time=chunk.message_start_time,
                               message_end_time=chunk.message_end_time,
                               chunk_start_offset=off, chunk_length=9 + len(body),
                               message_index_offsets={}, message_index_length=0,
                               compression=chunk.compression, compressed_size=len(chunk.data),
                               uncompressed_size=chunk.uncompressed_size)
            self.chunk_indexes.append(index)
            self.last_indexes = (index, indexes)
        elif op == _OP['message_index']:
            if self.last_indexes is not None and len(body) >= 2:
                index = self.last_indexes[0]
                index.message_index_offsets[struct.unpack_from('<H', body)[0]] = off
                index.message_index_length += 9 + len(body)
        elif op == _OP['metadata']:
            try:
                meta = Metadata.read(ReadDataStream(io.BytesIO(body)))
            except Exception:
                raise _Bad() from None
            self.metadata_indexes.append(MetadataIndex(offset=off, length=9 + len(body),
                                                       name=meta.name))
        if op not in (_OP['chunk'], _OP['message_index']):
            self.last_indexes = None if op != _OP['metadata'] else self.last_indexes


def _complete(fh, size):
    """Return True if the file ends with a footer and the magic (its summary is the writer's)."""
    if size < 2 * len(MAGIC) + 29:
        return False
    fh.seek(size - len(MAGIC) - 29)
    tail = fh.read(29 + len(MAGIC))
    return tail[29:] == MAGIC and tail[0] == _OP['footer'] and \
        struct.unpack_from('<Q', tail, 1)[0] == 20


def _scan(fh, size):
    fh.seek(0)
    if fh.read(len(MAGIC)) != MAGIC:
        raise BagError('not an MCAP file (no MCAP magic at its start)')
    scan, off = _Scan(), len(MAGIC)
    while off + 9 <= size:
        fh.seek(off)
        op, length = _HEAD.unpack(fh.read(9))
        if length > size - off - 9 or op in (0, _OP['data_end'], _OP['footer']):
            break                    # (opcode 0 is invalid: a zero-filled end)
        try:
            if op not in _DECODED:   # (an attachment, an index: its opcode, or 2 bytes, will do)
                body = fh.read(min(length, 2))
            elif length > MAX_CHUNK + (1 << 20):
                raise _Bad(f'it declares {length} bytes, more than a chunk of MAX_CHUNK')
            else:
                body = fh.read(length)
            scan.record(op, off, body)
        except _Bad as bad:
            if off + 9 + length < size:  # not a torn end: good data may follow
                raise BagError(f'the record at offset {off} (opcode {op:#04x}) is damaged '
                               f'({one_line(bad, 120)}) and {size - off - 9 - length} bytes '
                               'follow it: not cutting them off; nothing changed') from None
            break
        off += 9 + length
        scan.good = off
    # the last chunk's message indexes, cut short: written again from its records
    if scan.last_indexes is not None:
        index, seen = scan.last_indexes
        if set(index.message_index_offsets) != set(seen):
            scan.good = index.chunk_start_offset + index.chunk_length
            index.message_index_offsets, index.message_index_length = {}, 0
        else:
            scan.last_indexes = None
    scan.metadata_indexes = [m for m in scan.metadata_indexes
                             if m.offset + m.length <= scan.good]
    return scan


def _finish(fh, scan, metadata_text):
    """Cut the file at ``scan.good`` and write the end of an MCAP file after it."""
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import (DataEnd, Footer, MessageIndex, Metadata, MetadataIndex,
                              Statistics, SummaryOffset)
    fh.truncate(scan.good)
    fh.seek(scan.good)
    out = RecordBuilder()
    if scan.last_indexes is not None:
        index, seen = scan.last_indexes
        start = scan.good
        for cid, entries in seen.items():
            index.message_index_offsets[cid] = start + out.count
            MessageIndex(cid, entries).write(out)
        index.message_index_length = out.count
    offset = scan.good + out.count
    Metadata(name='rosbag2', metadata={'serialized_metadata': metadata_text}).write(out)
    scan.metadata_indexes = [m for m in scan.metadata_indexes if m.name != 'rosbag2'] + [
        MetadataIndex(offset=offset, length=scan.good + out.count - offset, name='rosbag2')]
    DataEnd(0).write(out)
    summary_start = scan.good + out.count
    summary = RecordBuilder()
    offsets = []

    def group(opcode, records):
        begin = summary.count
        for r in records:
            r.write(summary)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                     group_length=summary.count - begin))
    group(Opcode.SCHEMA, scan.schemas.values())
    group(Opcode.CHANNEL, scan.channels.values())
    times = list(scan.starts.values()) + list(scan.ends.values())
    group(Opcode.STATISTICS, [Statistics(
        attachment_count=0, channel_count=len(scan.channels),
        channel_message_counts=dict(scan.counts), chunk_count=len(scan.chunk_indexes),
        message_count=sum(scan.counts.values()),
        message_end_time=max(times) if times else 0,
        message_start_time=min(times) if times else 0,
        metadata_count=len(scan.metadata_indexes), schema_count=len(scan.schemas))])
    group(Opcode.CHUNK_INDEX, scan.chunk_indexes)
    group(Opcode.METADATA_INDEX, scan.metadata_indexes)
    summary_offset_start = summary_start + summary.count
    for o in offsets:
        o.write(summary)
    data = summary.end()             # (end() hands the bytes over and empties the builder)
    crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 20, summary_start,
                                 summary_offset_start), zlib.crc32(data))
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
           summary_crc=crc).write(summary)
    fh.write(out.end() + data + summary.end() + MAGIC)
    fh.flush()
    os.fsync(fh.fileno())


def _topics(scan):
    from beam_observer.recorded.codec import typestore
    out = []
    for cid, channel in sorted(scan.channels.items()):
        schema = scan.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else ''
        digest = channel.metadata.get('topic_type_hash', '')
        if not digest and msgtype:
            try:
                digest = typestore().hash_rihs01(msgtype)
            except Exception:          # a type rosbags does not know
                digest = ''
        out.append({'name': channel.topic, 'type': msgtype,
                    'offered_qos_profiles': channel.metadata.get('offered_qos_profiles', ''),
                    'type_description_hash': digest,
                    'message_count': scan.counts.get(cid, 0),
                    'start': scan.starts.get(cid), 'end': scan.ends.get(cid)})
    return out


def recover_file(path):
    """
    Close the MCAP file `path` if its end is missing; return a `FileReport`.

    Raises
    ------
    BagError
        Not an MCAP file.
    OSError
        The file cannot be read or written (a full disk, too).

    """
    size = os.path.getsize(path)
    with open(path, 'r+b') as fh:
        complete = _complete(fh, size)
        try:
            scan = _scan(fh, size)
        except BagError as err:
            raise BagError(f'{one_line(path, 160)}: {err}') from None
        topics = _topics(scan)
        report = FileReport(str(path), sum(scan.counts.values()), len(scan.chunk_indexes),
                            complete, 0 if complete else size - scan.good, topics)
        if not complete:
            meta = bag_metadata([Path(path).name], topics)
            _finish(fh, scan, dump_metadata(meta['rosbag2_bagfile_information']).strip())
    return report


_PLAIN = re.compile(r'[^/\\\x00]+\.mcap\Z')


def _files(bag):
    """
    Return the MCAP files of directory `bag` and whether its ``metadata.yaml`` lists them.

    The metadata's list if it is readable and names plain files that are
    there, else every ``*.mcap`` of the directory.
    """
    import yaml
    listed = None
    try:
        with open(bag / 'metadata.yaml', encoding='utf-8') as fh:
            listed = yaml.safe_load(fh.read(1 << 20))['rosbag2_bagfile_information'][
                'relative_file_paths']
    except Exception:               # no metadata.yaml (a killed recorder), or unreadable
        listed = None
    if isinstance(listed, list) and listed and all(
            isinstance(n, str) and _PLAIN.match(n) and n not in ('.mcap', '..mcap')
            for n in listed) and all((bag / n).is_file() for n in listed):
        return [bag / n for n in listed], True
    return sorted(p for p in bag.glob('*.mcap') if p.is_file()), False


def recover(path):
    """
    Recover the bag `path` (a rosbag2 directory of MCAP files, or one ``.mcap`` file).

    Every file is closed (`recover_file`), and a directory's
    ``metadata.yaml`` written again from what its files hold, unless every
    file was complete and a readable ``metadata.yaml`` lists them (then
    nothing is changed).

    Returns
    -------
    Report

    Raises
    ------
    BagError
        No such bag, no MCAP file in it, not MCAP.
    OSError
        A file that cannot be read or written.

    """
    p = Path(path)
    shown = one_line(path, 120)
    if p.is_file():
        if p.suffix != '.mcap':
            raise BagError(f'{shown}: not a .mcap file or a bag directory')
        return Report(shown, [recover_file(p)])
    if not p.is_dir():
        raise BagError(f'{shown}: no such bag (a rosbag2 directory or a .mcap file)')
    files, listed = _files(p)
    if not files:
        kind = ' (a sqlite3 bag: rosbag2 reindexes those)' if list(p.glob('*.db3')) else ''
        raise BagError(f'{shown}: no .mcap file in the bag directory{kind}')
    for f in files:                  # written in place: only the bag's own files
        if f.is_symlink() or f.stat().st_nlink > 1:
            raise BagError(f'{one_line(f, 160)}: a symbolic link or a file with other hard '
                           'links: recover writes in place, only plain files of the bag; '
                           'nothing changed')
    for f in files:                  # every file read first: one bad file changes none
        with open(f, 'rb') as fh:
            try:
                _scan(fh, os.path.getsize(f))
            except BagError as err:
                raise BagError(f'{one_line(f, 160)}: {err}'
                               + ('' if 'nothing changed' in str(err) else
                                  '; nothing changed')) from None
    reports = [recover_file(f) for f in files]
    if listed and all(r.complete for r in reports):
        return Report(shown, reports)
    by_name = {}
    for r in reports:
        for t in r.topics:
            old = by_name.get((t['name'], t['type']))
            if old is None:
                by_name[(t['name'], t['type'])] = dict(t)
                continue
            old['message_count'] += t['message_count']
            for key, pick in (('start', min), ('end', max)):
                vals = [v for v in (old[key], t[key]) if v is not None]
                old[key] = pick(vals) if vals else None
    write_metadata(p, bag_metadata([f.name for f in files], list(by_name.values())))
    return Report(shown, reports, metadata_written=True)
