"""The on-disk format of the map journal (:mod:`gdm_ros.online.journal.map_journal`): its names, its metadata.yaml,
what a journal folder may hold, and the reader that checks a journal file record by record and finds where a crash
cut it.

The reader frames the top-level mcap records itself (opcode, length, body) and parses each with the ``mcap``
package's record classes, because it must tell apart the two ways a file can end early: inside a record (the file
was cut: everything before that record is good) and with a complete record that is wrong (the file is damaged or
not a journal: nothing is trusted). ``mcap``'s own stream reader does not: it returns short reads at the end of a
file. What it accepts as the end of a cut file, and why, is in :meth:`JournalScan.tiles`.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Final

import yaml

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from gdm_ros.errors import JournalError
from gdm_ros.online.journal.journal_schema import MSGTYPE, QOS_KEEP_ALL, QOS_KEEP_LAST_10, TYPE_HASH, offered_qos

TILE_TOPIC: Final = '/imagined_map/tile'
REPLACED_TOPIC: Final = '/imagined_map/tile_replaced'
CELLS_TOPIC: Final = '/imagined_map/tile_cells'
STATIONS_TOPIC: Final = '/imagined_map/tile_stations'
TOPICS: Final = (TILE_TOPIC, REPLACED_TOPIC, CELLS_TOPIC, STATIONS_TOPIC)
RECORD: Final = 'gdm_ros.map_journal'  # the mcap Metadata record (and metadata.yaml custom_data prefix)
VERSION: Final = '2'  # 2: a stations message in each tile's chunk, points per centroid in its cells message
READABLE: Final = ('1', '2')  # a journal of format 1 is read (its tiles never follow corrections) and rewritten
LIBRARY: Final = f'gdm_ros map journal {VERSION}'

_MAGIC: Final = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_CHUNK, _OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END = 0x01, 0x06, 0x07, 0x0C, 0x0F
_MAX_RECORD: Final = 1 << 32  # larger length fields are damage, not a tile
#: Topics recorded with a keep-all QoS: the node publishes tile_replaced so (gdm_ros.ros.node.qos.TILE_REPLACED), and
#: a player of the journal offers what the bag records: a burst of replacements replayed on keep-last-10 loses
#: tiles. The others are reliable, volatile, keep last 10, as the node's tiles (gdm_ros.ros.node.qos.TILE).
KEEP_ALL: Final = frozenset({REPLACED_TOPIC})
#: The ``offered_qos_profiles`` metadata string of each topic's mcap channel.
CHANNEL_QOS: Final = {topic: QOS_KEEP_ALL if topic in KEEP_ALL else QOS_KEEP_LAST_10 for topic in TOPICS}
# libyaml when PyYAML has it: the pure-Python emitter takes tens of milliseconds for one metadata.yaml
DUMPER: Final = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_LOADER: Final = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class CutOff(Exception):
    """The file ends inside the record at ``offset``: a tile being written, or a torn write."""

    def __init__(self, offset: int, detail: str):
        self.offset = offset
        self.detail = detail


class _NotATile(Exception):
    """A chunk that parses but does not hold one tile."""


class JournalScan:
    """Reads a journal file record by record: the complete tiles, in order, and where and why it ends.

    Args:
        path: the file (for the messages).
        stream: it, opened for binary reading at its start.
        size: its size in bytes.
        cell: the cell side the journal must have been made with [m].
    """

    def __init__(self, path: Path, stream: IO[bytes], size: int, cell: float):
        self.path, self._stream, self._size, self._cell = path, stream, size, cell
        self._schemas: dict[int, Schema] = {}
        self._topics: dict[int, str] = {}
        self.closed = False  # the data section ended (DataEnd) and the file with the mcap magic
        self.data_end = 0

    def tiles(self) -> Iterator[tuple[int, int, str, bytes, bytes | None, bytes]]:
        """``(log_time, index, tile topic, cells CDR, stations CDR or None (format 1), tile CDR)`` of every
        complete tile, in file order.

        The file may end anywhere a crash can end it: inside any record (the bytes written so far of a tile, of
        the summary a close was writing, or of the first records); in zeros (pages a power loss allocated but never
        wrote); or with a last chunk whose CRC fails and after which no other tile follows (a torn write). All of
        these raise :class:`CutOff` after the complete tiles before them. After a DataEnd record (a close had
        begun) the tiles are complete and :attr:`closed` says whether the close finished.

        Raises:
            CutOff: the file ends early, at ``offset`` (every tile before it was yielded).
            JournalError: a complete record is wrong (damaged, another profile, topic, schema or layout, not a
                map journal, or one made with another cell side): nothing of the file is trusted.
        """
        self._header()
        for offset, opcode, body in self._records():
            if opcode == _OP_CHUNK:
                yield self._tile(offset, body)
            elif opcode == _OP_DATA_END:
                self.data_end = offset + 9 + len(body)
                self._stream.seek(self._size - len(_MAGIC))
                self.closed = self._stream.read() == _MAGIC
                return
            elif opcode != _OP_MESSAGE_INDEX:
                raise self._refuse(f'unexpected mcap record 0x{opcode:02x} at byte {offset}')
        self.data_end = self._size

    def _header(self) -> None:
        head = self._stream.read(len(_MAGIC))
        if head != _MAGIC[:len(head)]:
            raise self._refuse('not an mcap file (bad magic)')
        if len(head) < len(_MAGIC):
            raise CutOff(0, 'file ends inside the mcap magic' if head else 'empty file')
        records = self._records()
        _, opcode, body = next(records, (0, -1, b''))
        if opcode == -1:
            raise CutOff(len(_MAGIC), 'file ends after the mcap magic')
        if opcode != _OP_HEADER:
            raise self._refuse('no mcap header after the magic')
        header = Header.read(_stream(body))
        if header.profile != 'ros2':
            raise self._refuse(f'mcap profile is {header.profile!r}, not ros2')
        offset, opcode, body = next(records, (0, -1, b''))
        if opcode == -1 and header.library == LIBRARY:
            raise CutOff(self._stream.tell(), 'file ends before its journal record')
        record = Metadata.read(_stream(body)) if opcode == _OP_METADATA else None
        if record is None or record.name != RECORD:
            raise self._refuse(f'no {RECORD} record after the mcap header: not a map journal')
        if record.metadata.get('version') not in READABLE:
            raise self._refuse(f'journal format version {record.metadata.get("version")!r}, expected one of '
                               f'{", ".join(READABLE)}')
        if _number(record.metadata.get('cell', '')) != self._cell:
            raise self._refuse(f'journal made with cells of {record.metadata.get("cell")} m, not {self._cell:g} m '
                               f'(corridor.spacing); use another journal folder')

    def _records(self) -> Iterator[tuple[int, int, bytes]]:
        """``(offset, opcode, body)`` of every complete top-level record from the stream's position on."""
        while True:
            offset = self._stream.tell()
            prefix = self._stream.read(9)
            if not prefix:
                return
            if prefix[0] == 0 and self._zeros_from(offset):
                raise CutOff(offset, 'zero-filled tail')
            if len(prefix) < 9:
                raise CutOff(offset, 'file ends inside a record header')
            opcode, length = struct.unpack('<BQ', prefix)
            if opcode not in (_OP_HEADER, _OP_CHUNK, _OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END) \
                    or length > _MAX_RECORD:
                raise self._refuse(f'unexpected mcap record 0x{opcode:02x} of {length} bytes at byte {offset}')
            body = self._stream.read(length)
            if len(body) < length:
                raise CutOff(offset, f'file ends inside a record of {length} bytes')
            yield offset, opcode, body

    def _tile(self, offset: int, body: bytes) -> tuple[int, int, str, bytes, bytes | None, bytes]:
        try:
            return self._chunk_tile(offset, body)
        except (McapError, ValueError, struct.error, UnicodeDecodeError, _NotATile) as exc:
            if self._only_tail_after():
                raise CutOff(offset, f'last chunk is damaged ({exc}): a torn write') from None
            raise self._refuse(f'damaged chunk at byte {offset} ({exc}), followed by more tiles') from None

    def _chunk_tile(self, offset: int, body: bytes) -> tuple[int, int, str, bytes, bytes | None, bytes]:
        records = breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
        messages = []
        for record in records:
            if isinstance(record, Schema):
                self._schema(record)
            elif isinstance(record, Channel):
                self._channel(record)
            elif isinstance(record, Message):
                messages.append(record)
        topics = [self._topics.get(m.channel_id) for m in messages]
        if not _is_tile(topics) or len({m.sequence for m in messages}) != 1:
            raise _NotATile(f'it holds messages on {topics}, not a tile (its cells, its stations, then the tile)')
        stations = messages[1].data if len(messages) == 3 else None
        return messages[-1].log_time, messages[-1].sequence, str(topics[-1]), messages[0].data, stations, \
            messages[-1].data

    def _schema(self, schema: Schema) -> None:
        if schema.name != MSGTYPE or schema.encoding != 'ros2msg':
            raise self._refuse(f'schema {schema.name!r} ({schema.encoding}) is not {MSGTYPE} (ros2msg)')
        self._schemas[schema.id] = schema

    def _channel(self, channel: Channel) -> None:
        if channel.topic not in TOPICS or channel.message_encoding != 'cdr' or channel.schema_id not in self._schemas:
            raise self._refuse(f'channel {channel.topic!r} ({channel.message_encoding}) is not one of a map journal '
                               f'({", ".join(TOPICS)}, cdr {MSGTYPE})')
        self._topics[channel.id] = channel.topic

    def _only_tail_after(self) -> bool:
        """Whether no other tile follows (only its message indexes, zeros, a cut record): a torn last write."""
        here = self._stream.tell()
        try:
            return all(opcode == _OP_MESSAGE_INDEX for _, opcode, _ in self._records())
        except (CutOff, JournalError):
            return True
        finally:
            self._stream.seek(here)

    def _zeros_from(self, offset: int) -> bool:
        """Whether the file holds only zero bytes from ``offset`` (what a power loss leaves of unsynced writes)."""
        here = self._stream.tell()
        self._stream.seek(offset)
        try:
            while block := self._stream.read(1 << 20):
                if block.count(0) != len(block):
                    return False
            return True
        finally:
            self._stream.seek(here)

    def _refuse(self, reason: str) -> JournalError:
        return JournalError(self.path, f'{reason}; refusing to use it as a map journal (nothing was changed)')


def _is_tile(topics: list[str | None]) -> bool:
    """Whether a chunk's message topics are a tile's: cells, stations (format 2), then the tile."""
    middle = [STATIONS_TOPIC] if len(topics) == 3 else []
    return len(topics) in (2, 3) and topics[:-1] == [CELLS_TOPIC, *middle] and topics[-1] in (TILE_TOPIC,
                                                                                             REPLACED_TOPIC)


def read_tile_chunk(path: Path, offset: int) -> tuple[bytes, bytes | None, bytes]:
    """``(cells CDR, stations CDR or None, tile CDR)`` of the tile whose chunk record starts at ``offset`` of a
    journal file that :class:`JournalScan` has read through (so its layout is known good).

    Raises:
        JournalError: the file changed under the journal (the bytes there are not a tile's chunk).
    """
    try:
        with open(path, 'rb') as stream:
            stream.seek(offset)
            opcode, length = struct.unpack('<BQ', stream.read(9))
            body = stream.read(length)
            if opcode != _OP_CHUNK or len(body) != length:
                raise ValueError(f'no chunk record at byte {offset}')
            messages = [r for r in breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
                        if isinstance(r, Message)]
        if len(messages) not in (2, 3):
            raise ValueError(f'the chunk at byte {offset} holds {len(messages)} messages, not a tile')
    except (OSError, McapError, ValueError, struct.error) as exc:
        raise JournalError(path, f'reading the tile at byte {offset} failed ({exc}): was the file changed?') from None
    return messages[0].data, messages[1].data if len(messages) == 3 else None, messages[-1].data


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def bag_metadata(file_name: str, counts: dict[str, int], first: int, last: int, cell: float) -> dict[str, Any]:
    """metadata.yaml of a journal, rosbag2 version 9 (what Jazzy writes and ``ros2 bag info`` reads).

    Args:
        file_name: the mcap file's name.
        counts: messages per topic.
        first: log time of the first message [ns].
        last: log time of the last message [ns].
        cell: the cell side of the journal [m].
    """
    total = sum(counts.values())
    start, duration = (first, last - first) if total else (0, 0)
    topics = [{'topic_metadata': {'name': topic, 'type': MSGTYPE, 'serialization_format': 'cdr',
                                  'offered_qos_profiles': offered_qos(topic in KEEP_ALL),
                                  'type_description_hash': TYPE_HASH},
               'message_count': counts.get(topic, 0)} for topic in TOPICS]
    return {'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': 'mcap', 'relative_file_paths': [file_name],
        'duration': {'nanoseconds': duration}, 'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total, 'topics_with_message_count': topics,
        'compression_format': '', 'compression_mode': '',
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': total}],
        'custom_data': {f'{RECORD}.version': VERSION, f'{RECORD}.cell': repr(cell)},
        'ros_distro': 'jazzy'}}


def journal_file_name(folder: Path) -> str:
    """The name of a new journal's mcap file in ``folder``: ``<folder name>_0.mcap``, as rosbag2 names a bag's."""
    return f'{folder.name}_0.mcap'


def check_folder(folder: Path) -> str:
    """Create a missing journal folder; refuse one that holds anything but a journal; name its mcap file.

    A journal's file is named after the folder it was made in, and its metadata.yaml lists it. A folder copied or
    renamed since keeps that file and that list, and bag tools read the file the list names, whatever the folder
    is called: so the file is the one metadata.yaml lists (one plain ``.mcap`` name). Without a metadata.yaml (a
    kill between a journal's first file and its first metadata) it is ``<folder name>_0.mcap``, or else the
    folder's only ``.mcap`` file. Whether that file is a map journal is for :class:`JournalScan` to say: a name
    taken from the folder is no evidence either way.

    Returns:
        The name of the journal's mcap file in the folder (:func:`journal_file_name` for a new or empty folder).

    Raises:
        JournalError: not a folder, a folder that cannot be created or read, foreign files in it, or a
            metadata.yaml that is not a journal's.
    """
    try:
        if not folder.exists():
            try:
                folder.mkdir(parents=True)
            except OSError as exc:
                raise JournalError(folder, f'cannot create the journal folder: {exc}') from exc
            return journal_file_name(folder)
        if not folder.is_dir():
            raise JournalError(folder, 'exists and is not a folder; a map journal is a rosbag2 folder')
        names = set(os.listdir(folder))
    except JournalError:
        raise
    except OSError as exc:
        raise io_failure(folder, exc, 'reading the journal folder') from exc
    if 'metadata.yaml' in names:
        mcap_name = _listed_file(folder / 'metadata.yaml')
    else:
        default, found = journal_file_name(folder), sorted(n for n in names if _plain_mcap_name(n))
        mcap_name = default if default in names or len(found) != 1 else found[0]
    ours = {'metadata.yaml', mcap_name, f'.{mcap_name}.rewrite', '.metadata.yaml.tmp'}
    foreign = sorted(names - ours)
    if foreign:
        raise JournalError(folder, f'holds {", ".join(foreign[:5])}{" ..." if len(foreign) > 5 else ""}, which '
                                   f'no map journal has; choose an empty or new folder (nothing was changed)')
    if 'metadata.yaml' in names and mcap_name not in names:
        raise JournalError(folder, f'metadata.yaml names {mcap_name}, which is missing (nothing was changed)')
    return mcap_name


def _listed_file(meta_path: Path) -> str:
    """The one mcap file a journal's metadata.yaml lists.

    Raises:
        JournalError: it cannot be read, is not rosbag2 metadata, or lists anything but one plain mcap file name.
    """
    try:
        text = meta_path.read_text(encoding='utf-8')
    except OSError as exc:
        raise io_failure(meta_path, exc, 'reading the journal\'s metadata.yaml') from exc
    try:
        info = yaml.load(text, Loader=_LOADER)['rosbag2_bagfile_information']
        storage, files = info['storage_identifier'], list(info['relative_file_paths'])
    except (UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise JournalError(meta_path, f'unreadable rosbag2 metadata ({type(exc).__name__}: {exc}); '
                                      f'not a map journal (nothing was changed)') from None
    if storage != 'mcap' or len(files) != 1 or not _plain_mcap_name(files[0]):
        raise JournalError(meta_path, f'a {storage} bag of {files}, not a map journal (mcap, one file: '
                                      f'[{journal_file_name(meta_path.parent)}]); nothing was changed')
    return str(files[0])


def _plain_mcap_name(name: object) -> bool:
    """Whether ``name`` is an ``.mcap`` file name with no folder part (never a path out of the folder)."""
    return isinstance(name, str) and name.endswith('.mcap') and '/' not in name and '\0' not in name


#: errno values of a disk that takes no more bytes (full, over quota, or over the process's file size limit)
_NO_ROOM: Final = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
#: errno values of a folder or file the node may not read or write
_NO_ACCESS: Final = frozenset({errno.EACCES, errno.EPERM, errno.EROFS})


def io_failure(path: Path, exc: OSError, doing: str, outcome: str = 'nothing was changed') -> JournalError:
    """The one-line :class:`JournalError` for an ``OSError`` while ``doing`` something to a journal: what failed,
    why, what to do about it, and ``outcome`` (what it left of the journal)."""
    if exc.errno in _NO_ROOM:
        todo = ('free space on its disk (or move the journal folder to a disk with room, or raise the file size '
                'limit) and start the node again')
    elif exc.errno in _NO_ACCESS:
        todo = ('make the journal folder and its files readable and writable for the user running the node (or '
                'set journal to another folder) and start the node again')
    else:
        todo = 'fix that (or set journal to another folder) and start the node again'
    return JournalError(path, f'{doing} failed ({exc.strerror or exc}): {todo}; {outcome}')


def lock_folder(folder: Path) -> int:
    """An exclusive flock on the folder (two nodes on one journal would interleave their tiles).

    Raises:
        JournalError: another process holds it, or the folder cannot be opened.
    """
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as exc:
        raise io_failure(folder, exc, 'opening the journal folder') from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise JournalError(folder, 'the journal is open in another process') from None
    return fd


def write_metadata(folder: Path, metadata: dict[str, Any], sync: bool) -> None:
    """Replace metadata.yaml atomically (a reader sees the old or the new one, never half of one).

    Raises:
        OSError: it could not be written (the temporary file is removed; the old metadata.yaml stays).
    """
    tmp = folder / '.metadata.yaml.tmp'
    try:
        with open(tmp, 'w', encoding='utf-8') as out:
            yaml.dump(metadata, out, Dumper=DUMPER, default_flow_style=False, sort_keys=False)
            out.flush()
            if sync:
                os.fsync(out.fileno())
        os.replace(tmp, folder / 'metadata.yaml')
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
    if sync:
        sync_folder(folder)


def sync_folder(folder: Path) -> None:
    """fsync the folder, so that a rename in it survives a power loss."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
