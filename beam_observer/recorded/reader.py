"""
Opening rosbag2 bags and MCAP files for reading, checked first (docs/replay.md).

rosbags (public names only) opens rosbag2 directories (sqlite3 or MCAP
storage, ``metadata.yaml``) and bare ``.mcap`` files and lists their
connections; the messages of MCAP files are read through the mcap library
(`mcap_library_messages`: its ``NonSeekingReader``, a linear read that
checks the data-section and chunk CRCs, with the package's JointState
decoder plugged in as its ``DecoderFactory``, `JointStateDecoderFactory`),
sqlite3 bags through rosbags (`iter_messages`).

Before any library reads an MCAP file, `check_mcap` walks it
(`beam_observer.recorded.scan.mcap_blocks`): lengths against the file, the
chunk size cap `beam_observer.recorded.scan.MAX_CHUNK_BYTES`, the CRCs, the
summary's chunk indexes and redeclared channel ids.  The linear reader, not
the seeking one, reads the messages: it reads the chunks the walk checked.  A
``metadata.yaml`` may name only plain files inside the bag directory
(`check_metadata`).
"""

import contextlib
import os
from pathlib import Path

from beam_observer.recorded.codec import JOINT_STATE, JointStateDecoder, MalformedMessage
from beam_observer.recorded.errors import BagError, one_line
from beam_observer.recorded.scan import mcap_blocks
from mcap.decoder import DecoderFactory


def check_metadata(path):
    """
    Refuse a ``metadata.yaml`` whose ``relative_file_paths`` leave the bag directory.

    Only plain file names are allowed: no ``..``, no absolute path, no
    separator, no control character, no symbolic link to a file outside the
    directory (rosbags reads the base name inside the directory, the MCAP
    readers would follow the path: both must read the same file).  Nothing to
    check for a bare file or a directory without (or with an unreadable)
    ``metadata.yaml``: rosbags reports those.

    Raises
    ------
    BagError
        A file name that is not plain.

    """
    import yaml
    p = Path(path)
    meta = p / 'metadata.yaml'
    if not p.is_dir() or not meta.is_file():
        return
    try:
        with open(meta, 'rb') as fh:
            info = yaml.load(fh.read(1 << 20), Loader=getattr(yaml, 'CSafeLoader',
                                                              yaml.SafeLoader))
        files = info['rosbag2_bagfile_information']['relative_file_paths']
    except Exception:            # unreadable: rosbags says why
        return
    if not isinstance(files, list):
        raise BagError(f'{meta}: relative_file_paths is not a list of file names')
    inside = p.resolve()
    for name in files:
        if not isinstance(name, str) or name in ('', '.', '..') or '/' in name \
                or '\\' in name or not name.isprintable() or os.path.isabs(name):
            raise BagError(f'{meta}: relative_file_paths names {one_line(repr(name), 80)}: '
                           'only plain file names inside the bag directory are allowed')
        if (p / name).is_symlink() and (p / name).resolve().parent != inside:
            raise BagError(f'{meta}: relative_file_paths names {one_line(repr(name), 80)}, '
                           'a symbolic link out of the bag directory: only files inside it '
                           'are allowed')


_SQLITE_MAGIC = b'SQLite format 3\x00'


def check_sqlite(path):
    """
    Refuse a sqlite3 bag whose database computes what it returns (before rosbags reads it).

    The size of a row rosbags reads is bounded by the file only if every
    value is stored in it: a generated column (``data BLOB GENERATED ALWAYS
    AS (zeroblob(900000000))``: 900 MB per message from a 30 kB file) or a
    view (a recursive one never ends) is not, and rosbag2 writes neither.
    Every SQLite file of the bag directory is checked, whatever its name.

    Raises
    ------
    BagError
        A view, a virtual table or a generated column; a database that
        does not open.

    """
    import sqlite3
    p = Path(path)
    if not p.is_dir():
        return
    for f in sorted(p.iterdir()):
        try:
            with open(f, 'rb') as fh:
                if fh.read(16) != _SQLITE_MAGIC:
                    continue
        except OSError:                 # a directory, unreadable: rosbags says why
            continue
        shown = one_line(f, 160)
        try:
            con = sqlite3.connect(f'{f.resolve().as_uri()}?mode=ro', uri=True)
        except sqlite3.Error as err:
            raise BagError(f'{shown}: the database does not open ({one_line(err)})') from None
        try:
            for kind, name, sql in con.execute('SELECT type, name, sql FROM sqlite_master'):
                what = ('a view' if kind == 'view' else 'a virtual table'
                        if kind == 'table' and (sql or '').lstrip()[:14].upper()
                        == 'CREATE VIRTUAL' else None)
                if what is None and kind == 'table' and any(
                        hidden for (hidden,) in con.execute(
                            'SELECT hidden FROM pragma_table_xinfo(?)', (name,))):
                    what = 'a generated column'
                if what:
                    raise BagError(f'{shown}: {one_line(repr(name), 60)} is {what}, computed '
                                   'on reading rather than stored (rosbag2 writes none): '
                                   'refused; nothing written')
        except sqlite3.Error as err:
            raise BagError(f'{shown}: the database is damaged ({one_line(err)})') from None
        finally:
            con.close()


#: Largest file of a file-compressed bag accepted once decompressed (bytes): `uncompressed`
#: writes the decompressed copy to a temporary directory and stops there.
MAX_FILE_BYTES = 16 << 30


@contextlib.contextmanager
def uncompressed(path):
    """
    Yield `path`, or for a file-compressed rosbag2 bag a checked decompressed copy of it.

    rosbags decompresses a bag of ``compression_mode: file`` into a temporary
    directory without a bound, and then reads what it wrote unchecked; a
    bag of ``compression_mode: message`` it decompresses message by message
    without a bound.  So the files of a file-compressed bag are decompressed
    here, as a stream, into a temporary directory, each to at most
    `MAX_FILE_BYTES`, with a ``metadata.yaml`` that says so: the copy is an
    ordinary bag, read and checked as any other.  Per-message compression is
    refused.

    Raises
    ------
    BagError
        A file beyond the cap or that does not decompress, no space left,
        per-message compression (and `check_metadata`'s errors).

    """
    import shutil
    import tempfile

    import yaml
    p = Path(path)
    meta = p / 'metadata.yaml'
    info = None
    if p.is_dir() and meta.is_file():
        check_metadata(p)
        try:
            with open(meta, 'rb') as fh:
                info = yaml.load(fh.read(1 << 20), Loader=getattr(yaml, 'CSafeLoader',
                                                                  yaml.SafeLoader))
            mode = str(info['rosbag2_bagfile_information'].get('compression_mode')
                       or '').lower()
        except Exception:           # unreadable: rosbags says why
            mode = ''
    else:
        mode = ''
    if mode in ('', 'none'):
        yield path
        return
    if mode != 'file':
        raise BagError(f'{path}: compression_mode {one_line(mode, 40)} is not supported '
                       '(rosbags would decompress every message without a bound): '
                       'decompress the bag first')
    bag = info['rosbag2_bagfile_information']
    with tempfile.TemporaryDirectory(prefix='beam_observer_bag_') as tmp:
        names = []
        for name in bag['relative_file_paths']:
            src = p / name
            dst = Path(tmp) / Path(name).stem
            names.append(dst.name)
            try:
                _decompress_file(src, dst)
            except OSError as err:
                raise BagError(f'{src}: cannot be decompressed into {tmp} '
                               f'({one_line(err.strerror or err)}); nothing written') from None
        bag = {**bag, 'compression_mode': '', 'compression_format': '',
               'relative_file_paths': names,
               'files': [{**f, 'path': Path(f['path']).stem} for f in bag.get('files') or []
                         if isinstance(f, dict) and isinstance(f.get('path'), str)]}
        with open(Path(tmp) / 'metadata.yaml', 'w') as fh:
            yaml.safe_dump({'rosbag2_bagfile_information': bag}, fh)
        try:
            yield tmp
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def _decompress_file(src, dst, piece=1 << 20):
    """Decompress the zstd file `src` to `dst` as a stream, refused past `MAX_FILE_BYTES`."""
    import zstandard
    limit, written = MAX_FILE_BYTES, 0
    try:
        with open(src, 'rb') as fh, open(dst, 'wb') as out, \
                zstandard.ZstdDecompressor().stream_reader(fh) as reader:
            while True:
                data = reader.read(piece)
                if not data:
                    break
                written += len(data)
                if written > limit:
                    raise BagError(f'{src}: decompresses to more than {limit} bytes, the limit '
                                   '(MAX_FILE_BYTES); nothing written')
                out.write(data)
    except zstandard.ZstdError as err:
        raise BagError(f'{src}: does not decompress ({one_line(err)}); nothing '
                       'written') from None


@contextlib.contextmanager
def open_bag(path, checked=False):
    """
    Open a rosbag2 directory (sqlite3 or MCAP) or a bare ``.mcap`` file for reading.

    Unless `checked` (the caller did both already), a file-compressed bag is
    decompressed first (`uncompressed`) and every MCAP file is checked
    (`check_mcap`) before rosbags reads anything: ``play`` and the tests get
    the same refusals as ``replay``.

    Yields
    ------
    rosbags.rosbag2.Reader
        Opened, closed at the end: ``with open_bag(p) as reader``.

    Raises
    ------
    BagError
        Not there, not a bag, unreadable metadata or storage, truncated, a
        ``metadata.yaml`` naming files outside the bag (`check_metadata`),
        what `uncompressed` and `check_mcap` refuse.

    """
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError
    p = Path(path)
    if not p.exists():
        raise BagError(f'{path}: no such bag (a rosbag2 directory or a .mcap file)')
    with contextlib.ExitStack() as stack:
        if not checked:
            p = Path(stack.enter_context(uncompressed(p)))
            files = mcap_files(p)
            if files is not None:
                check_mcap(files)
        check_metadata(p)
        check_sqlite(p)
        try:
            reader = Reader(p)
            reader.open()
        except ReaderError as err:
            raise BagError(f'{path}: not a readable rosbag2 bag: {one_line(err)}') from None
        except Exception as err:       # rosbags' storage layers raise their own kinds
            raise BagError(f'{path}: not a readable rosbag2 bag ({type(err).__name__}: '
                           f'{one_line(err)})') from None
        stack.callback(reader.close)
        yield reader


def connections_of(reader, topic, msgtype=JOINT_STATE, required=True):
    """
    Return the bag's connections on `topic`, checked to carry `msgtype`.

    Raises
    ------
    BagError
        `topic` absent (if `required`; the topics present are listed) or of
        another type.

    """
    found = [c for c in reader.connections if c.topic == topic]
    if not found:
        if not required:
            return []
        have = ', '.join(sorted({f'{c.topic} ({c.msgtype})' for c in reader.connections}))
        raise BagError(f'topic {topic} is not in the bag (it has: '
                       f'{one_line(have or "nothing")})')
    wrong = [c.msgtype for c in found if c.msgtype != msgtype]
    if wrong:
        raise BagError(f'topic {topic} carries {one_line(wrong[0], 80)}, expected {msgtype}')
    return found


def damaged(path, err):
    """Return the `BagError` of an exception raised part-way through a damaged file."""
    if isinstance(err, BagError):
        return err
    return BagError(f'{path}: the bag is damaged part-way ({type(err).__name__}: '
                    f'{one_line(err)}); nothing written')


def guard(stream, path):
    """Re-raise what a damaged file raises part-way as one `BagError` (`damaged`)."""
    try:
        yield from stream
    except Exception as err:
        raise damaged(path, err) from None


def iter_messages(reader, connections, path):
    """
    Yield ``(connection, receive_ns, raw)`` through rosbags, in its order (receive time).

    Raises
    ------
    BagError
        The storage is cut short or corrupt part-way (what was read before
        is not used: the caller writes nothing).

    """
    yield from guard(reader.messages(connections=connections), path)


def mcap_files(path):
    """
    Return the MCAP files of a bag, else None (a sqlite3 or file-compressed bag).

    A directory's files are those its ``metadata.yaml`` lists when its
    ``storage_identifier`` is ``mcap`` and it is not compressed (mode empty
    or ``none``, as rosbags reads it), whatever their names end with.

    Raises
    ------
    BagError
        A ``metadata.yaml`` naming files outside the bag (`check_metadata`).

    """
    import yaml
    p = Path(path)
    if p.is_file():
        return [p] if p.suffix == '.mcap' else None
    check_metadata(p)
    try:
        with open(p / 'metadata.yaml', 'rb') as fh:
            info = yaml.load(fh.read(1 << 20), Loader=getattr(yaml, 'CSafeLoader',
                                                              yaml.SafeLoader))[
                'rosbag2_bagfile_information']
        mode = str(info.get('compression_mode') or '').lower()
        if info.get('storage_identifier') != 'mcap' or mode not in ('', 'none'):
            return None                  # (rosbags reads 'none' as uncompressed, too)
        files = [p / f for f in info['relative_file_paths']]
    except (OSError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        return None
    # rosbags opens the listed files by storage_identifier, whatever their suffix
    return files if all(f.is_file() for f in files) else None


def check_mcap(files):
    """
    Walk MCAP `files` once and refuse a hostile or damaged one before any library reads it.

    The records inside the chunks too, and the summary's indexes against
    them, so that every reader (the scan, the mcap library, rosbags) reads
    the same messages or none.

    Returns
    -------
    int
        The bytes of their records once decompressed (what a reader holding
        them all would hold).

    Raises
    ------
    BagError
        What `beam_observer.recorded.scan.mcap_blocks` refuses.

    """
    totals = {}
    for _ in mcap_blocks(files, (), totals):
        pass
    return totals['bytes']


def tolerant_decoder():
    """
    Return a fresh `JointStateDecoder` that returns a `MalformedMessage` instead of raising it.

    For a stream of messages that goes on past a bad one (the mcap
    library's iterator would end at an exception), whose caller counts the
    bad ones as the node does.
    """
    decode = JointStateDecoder()

    def decoder(data):
        try:
            return decode(data)
        except MalformedMessage as err:
            return err
    return decoder


class JointStateDecoderFactory(DecoderFactory):
    """
    The mcap library's ``DecoderFactory`` for ``sensor_msgs/msg/JointState`` in CDR.

    ``decoder_for`` returns a fresh `tolerant_decoder` (the library keeps
    one per channel); a message that does not decode comes back as its
    `MalformedMessage` (returned, not raised: the library's iterator would
    end) for the caller to count as the node does.
    """

    def decoder_for(self, message_encoding, schema):
        """Return a decoder for CDR JointStates, else None."""
        if message_encoding != 'cdr' or schema is None or schema.name != JOINT_STATE:
            return None
        return tolerant_decoder()


def mcap_library_messages(files, topics):
    """
    Yield ``(topic, log_time_ns, sample)`` on `topics` in file order, through the mcap library.

    `sample` is a `JointStateSample` or the `MalformedMessage` of a message
    that does not decode.  Call `check_mcap` on `files` first.

    Raises
    ------
    BagError
        A CRC mismatch or a damaged record (the library's errors, one line).

    """
    from mcap.reader import NonSeekingReader
    factories = [JointStateDecoderFactory()]
    topics = list(topics)
    for path in files:
        with open(path, 'rb') as fh:
            reader = NonSeekingReader(fh, validate_crcs=True, decoder_factories=factories,
                                      record_size_limit=Path(path).stat().st_size)
            stream = reader.iter_decoded_messages(topics=topics, log_time_order=False)
            for _, channel, message, sample in guard(stream, path):
                yield channel.topic, message.log_time, sample
