"""rosbag2 bags (metadata version 9, what ROS 2 Jazzy writes) without a ROS install, via ``rosbags``.

Writing: :class:`BagWriter` builds a bag in a hidden temporary sibling folder and renames it into place only when
everything, metadata.yaml included, is written, so an interrupted conversion never leaves a folder that looks like
a complete bag, and an existing output folder is refused, never overwritten. Messages are ``rosbags`` typestore
objects (built with :mod:`gdm_ros.ros.bags.bag_messages`) serialized to CDR, so no rclpy is needed.

Reading: :func:`bag_info` and :func:`iter_messages` give the topics, their recorded QoS and the raw CDR messages
with their log times. Every problem (missing folder, unreadable metadata, truncated or corrupt storage file)
becomes a :class:`~gdm_ros.errors.BagError` that names the bag and the reason.

Bag-level metadata of gdm_ros (e.g. the ``ground_offset`` of the pose frame) lives in the ``custom_data`` map of
metadata.yaml, under keys starting with ``gdm_ros.`` (see :data:`CUSTOM_PREFIX`).
"""
from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Final, Literal

import yaml
from rosbags.interfaces import (
    ConnectionExtRosbag2,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.typesys import Stores, get_typestore

from gdm_ros.errors import BagError

STORAGES = ('mcap', 'sqlite3')
COMPRESSIONS = ('none', 'zstd')
BAG_VERSION: Final[Literal[9]] = 9
CUSTOM_PREFIX = 'gdm_ros.'

_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy message typestore (named explicitly: the library's latest store is a newer distro)."""
    return get_typestore(Stores.ROS2_JAZZY)


def make_qos(reliability: str = 'reliable', durability: str = 'volatile', depth: int | None = 10) -> Qos:
    """A QoS profile to record as a topic's ``offered_qos_profiles``.

    Args:
        reliability: ``reliable`` or ``best_effort``.
        durability: ``volatile`` or ``transient_local``.
        depth: keep-last history depth (>= 1); None: keep all (recorded with depth 0, as rosbag2 does).

    Raises:
        BagError: unknown policy name or depth < 1.
    """
    try:
        rel = QosReliability[reliability.upper()]
        dur = QosDurability[durability.upper()]
    except KeyError as exc:
        raise BagError(f'unknown QoS policy {exc.args[0]!r}') from None
    if depth is not None and depth < 1:
        raise BagError(f'QoS depth must be >= 1, got {depth}')
    # Zero durations mean "not set" (rmw default, i.e. infinite), as rclpy's QoSProfile defaults.
    zero = QosTime(0, 0)
    history = QosHistory.KEEP_ALL if depth is None else QosHistory.KEEP_LAST
    return Qos(history, int(depth or 0), rel, dur, zero, zero, QosLiveliness.AUTOMATIC, zero, False)


RELIABLE_QOS = make_qos('reliable', 'volatile', 10)


# ----------------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------------

class BagWriter:
    """Write one rosbag2 bag atomically; use as a context manager.

    Example::

        with BagWriter(out, storage='mcap', compression='zstd', custom_data={'gdm_ros.ground_offset': '1.73'}) as bag:
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
            bag.write('/odom', t_ns, odometry_msg(...))

    The bag is written to ``<parent>/.<name>.partial-XXXX/<name>`` and renamed to ``path`` when the ``with``
    block ends without an exception; on an exception the temporary folder is removed and ``path`` is untouched.

    Args:
        path: output bag folder; must not exist; its parent must exist.
        storage: ``mcap`` (default) or ``sqlite3``.
        compression: ``none`` or ``zstd``. mcap compresses its chunks (read natively by rosbag2 and the mcap
            tools); sqlite3 compresses each message (rosbag2's ``message`` compression mode).
        custom_data: string key/values stored in metadata.yaml ``custom_data``.

    Raises:
        BagError: bad storage/compression name, output exists, parent missing, or a write failed.
    """

    def __init__(self, path: str | Path, storage: str = 'mcap', compression: str = 'none',
                 custom_data: Mapping[str, str] | None = None):
        if storage not in STORAGES:
            raise BagError(f'unknown bag storage {storage!r}; choose one of {", ".join(STORAGES)}')
        if compression not in COMPRESSIONS:
            raise BagError(f'unknown bag compression {compression!r}; choose one of {", ".join(COMPRESSIONS)}')
        self.path = Path(path)
        self.storage = storage
        self.compression = compression
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._writer: Writer | None = None
        self._tmp_root: Path | None = None
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        check_output_free(self.path)
        self._tmp_root = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.partial-', dir=self.path.parent))
        try:
            writer = Writer(self._tmp_root / self.path.name, version=BAG_VERSION,
                            storage_plugin=_PLUGINS[self.storage])
            if self.compression == 'zstd':
                mode = CompressionMode.STORAGE if self.storage == 'mcap' else CompressionMode.MESSAGE
                writer.set_compression(mode, CompressionFormat.ZSTD)
            for key, value in self.custom_data.items():
                writer.set_custom_data(key, value)
            writer.open()
        except (WriterError, OSError) as exc:
            shutil.rmtree(self._tmp_root, ignore_errors=True)
            raise BagError(f'{self.path}: cannot create bag: {exc}') from exc
        self._writer = writer
        return self

    def add_topic(self, topic: str, msgtype: str, qos: Qos | Iterable[Qos] = RELIABLE_QOS) -> None:
        """Declare a topic with its message type (e.g. ``nav_msgs/msg/Path``) and offered QoS profile(s).

        Raises:
            BagError: bag not open, topic declared twice, or unknown message type.
        """
        writer = self._require_open()
        if topic in self._connections:
            raise BagError(f'{self.path}: topic {topic} declared twice')
        if msgtype not in typestore().types:
            raise BagError(f'{self.path}: unknown message type {msgtype!r} for topic {topic}')
        profiles = [qos] if isinstance(qos, Qos) else list(qos)
        try:
            self._connections[topic] = writer.add_connection(topic, msgtype, typestore=typestore(),
                                                             offered_qos_profiles=profiles)
        except WriterError as exc:
            raise BagError(f'{self.path}: cannot add topic {topic}: {exc}') from exc
        self._types[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, msg: object) -> None:
        """Serialize a typestore message and write it at log time ``stamp_ns``.

        Raises:
            BagError: unknown topic, wrong message type, or a storage write failed.
        """
        msgtype = self._types.get(topic)
        if msgtype is None:
            raise BagError(f'{self.path}: topic {topic} was not declared with add_topic')
        if getattr(msg, '__msgtype__', None) != msgtype:
            raise BagError(f'{self.path}: topic {topic} carries {msgtype}, got {getattr(msg, "__msgtype__", msg)!r}')
        self.write_cdr(topic, stamp_ns, typestore().serialize_cdr(msg, msgtype))

    def write_cdr(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> None:
        """Write already serialized CDR bytes at log time ``stamp_ns`` (>= 0).

        Raises:
            BagError: unknown topic, negative time, or a storage write failed.
        """
        writer = self._require_open()
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f'{self.path}: topic {topic} was not declared with add_topic')
        if stamp_ns < 0:
            raise BagError(f'{self.path}: negative log time {stamp_ns} on {topic}')
        try:
            writer.write(conn, int(stamp_ns), data)
        except (WriterError, OSError) as exc:
            raise BagError(f'{self.path}: writing {topic} failed: {exc}') from exc
        self.counts[topic] += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        writer, self._writer = self._writer, None
        tmp_root, self._tmp_root = self._tmp_root, None
        if writer is None or tmp_root is None:
            return
        try:
            if exc_type is not None:
                try:
                    writer.abort()
                except Exception:  # noqa: BLE001 - the original exception is the one to report
                    pass
                return
            try:
                writer.close()
                check_output_free(self.path)
                # A directory rename within one file system is atomic: readers see no bag or the whole bag.
                os.rename(tmp_root / self.path.name, self.path)
            except (WriterError, OSError) as exc:
                raise BagError(f'{self.path}: finishing the bag failed: {exc}') from exc
        finally:
            shutil.rmtree(tmp_root, ignore_errors=True)

    def _require_open(self) -> Writer:
        if self._writer is None:
            raise BagError(f'{self.path}: bag is not open (use BagWriter as a context manager)')
        return self._writer


def check_output_free(path: str | Path) -> None:
    """Refuse an output bag folder that exists already or whose parent is missing.

    Raises:
        BagError: the path exists (bags are never overwritten) or its parent folder does not exist.
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise BagError(f'{path} exists already; bags are never overwritten, choose a new output folder')
    if not path.parent.is_dir():
        raise BagError(f'{path}: parent folder {path.parent} does not exist')


# ----------------------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag: name, message type, message count and the QoS profiles recorded for it."""

    name: str
    msgtype: str
    message_count: int
    qos: tuple[Qos, ...]


@dataclass(frozen=True)
class BagInfo:
    """What a bag's metadata says.

    Attributes:
        start_ns: log time of the first message (0 for an empty bag).
        end_ns: log time of the last message (0 for an empty bag).
        custom: metadata.yaml ``custom_data`` (gdm_ros keys start with :data:`CUSTOM_PREFIX`).
    """

    path: Path
    version: int
    storage: str
    compression: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: dict[str, BagTopic] = field(default_factory=dict)
    custom: dict[str, str] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message, in seconds."""
        return (self.end_ns - self.start_ns) * 1e-9


@dataclass(frozen=True)
class BagMessage:
    """One stored message: topic, type, log time in ns and the raw CDR bytes."""

    topic: str
    msgtype: str
    stamp_ns: int
    data: bytes


def _read_metadata(path: Path) -> dict:
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if not path.is_dir():
        raise BagError(f'{path}: not a bag folder (a rosbag2 bag is a folder with metadata.yaml)')
    meta_path = path / 'metadata.yaml'
    if not meta_path.is_file():
        raise BagError(f'{path}: no metadata.yaml; not a complete rosbag2 bag (interrupted recording?)')
    try:
        meta = yaml.safe_load(meta_path.read_text(encoding='utf-8'))
        info = meta['rosbag2_bagfile_information']
        int(info['version'])
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagError(f'{meta_path}: unreadable rosbag2 metadata ({type(exc).__name__}: {exc})') from None
    return info


def _open_reader(path: Path) -> Reader:
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError) as exc:
        raise BagError(f'{path}: cannot open bag (truncated or corrupt?): {exc}') from None
    except Exception as exc:  # noqa: BLE001 - corrupt files make the storage parsers fail in arbitrary ways
        raise BagError(f'{path}: corrupt bag ({type(exc).__name__}: {exc})') from None
    return reader


def bag_info(path: str | Path) -> BagInfo:
    """Read a bag's metadata: version, storage, topics with counts and recorded QoS, custom data.

    The storage file is opened too, so a bag whose data file is missing or damaged at its ends is reported here.

    Raises:
        BagError: not a bag, unreadable metadata, unsupported version, missing or corrupt storage file.
    """
    path = Path(path)
    meta = _read_metadata(path)
    reader = _open_reader(path)
    try:
        topics = {}
        for conn in reader.connections:
            ext = conn.ext
            qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
            topics[conn.topic] = BagTopic(conn.topic, conn.msgtype, int(conn.msgcount), qos)
        count = int(reader.message_count)
        mode = reader.compression_mode or ''
        compression = f'{reader.compression_format} ({mode})' if mode else ''
        if not compression and meta.get('storage_identifier') == 'mcap':
            compression = _mcap_chunk_compression(reader)
        custom = {str(k): str(v) for k, v in (meta.get('custom_data') or {}).items()}
        return BagInfo(path=path, version=int(meta['version']), storage=str(meta.get('storage_identifier', '')),
                       compression=compression, start_ns=int(reader.start_time) if count else 0,
                       end_ns=int(reader.end_time) - 1 if count else 0, message_count=count, topics=topics,
                       custom=custom)
    finally:
        reader.close()


def _mcap_chunk_compression(reader: Reader) -> str:
    chunks = [c for s in getattr(reader.storage, 'storages', []) for c in getattr(s, 'chunks', [])]
    names = sorted({c.compression for c in chunks if c.compression})
    return ', '.join(f'{n} (mcap chunks)' for n in names)


def iter_messages(path: str | Path, topics: Iterable[str] | None = None, start_ns: int | None = None,
                  stop_ns: int | None = None) -> Iterator[BagMessage]:
    """Yield a bag's messages in log-time order, as raw CDR bytes.

    Args:
        path: the bag folder.
        topics: topic names to read (default: all). Unknown names raise.
        start_ns: first log time to yield (inclusive), or None.
        stop_ns: log time to stop before (exclusive), or None.

    Raises:
        BagError: not a bag, an unknown topic, or a truncated/corrupt storage file (including one that ends
            before all the messages its metadata announces, when the whole bag is read).
    """
    path = Path(path)
    _read_metadata(path)
    reader = _open_reader(path)
    try:
        wanted = None if topics is None else list(dict.fromkeys(topics))
        known = {c.topic for c in reader.connections}
        if wanted is not None and (missing := [t for t in wanted if t not in known]):
            raise BagError(f'{path}: no topic {", ".join(missing)} in this bag (it has {", ".join(sorted(known))})')
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        expected = {c.topic: int(c.msgcount) for c in conns}
        seen = dict.fromkeys(expected, 0)
        try:
            for conn, stamp, data in reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                seen[conn.topic] += 1
                yield BagMessage(conn.topic, conn.msgtype, int(stamp), bytes(data))
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged chunk or page fails inside the storage parser
            raise BagError(f'{path}: corrupt bag data ({type(exc).__name__}: {exc})') from None
        if start_ns is None and stop_ns is None:
            short = {t: (seen[t], n) for t, n in expected.items() if seen[t] < n}
            if short:
                detail = ', '.join(f'{t} {got}/{n}' for t, (got, n) in short.items())
                raise BagError(f'{path}: bag is truncated: fewer messages than its metadata announces ({detail})')
    finally:
        reader.close()


def deserialize(message: BagMessage) -> object:
    """Decode a stored message into a typestore object.

    Raises:
        BagError: the bytes do not decode as the message's type.
    """
    try:
        return typestore().deserialize_cdr(message.data, message.msgtype)
    except Exception as exc:  # noqa: BLE001 - the CDR decoder raises assorted errors on bad bytes
        raise BagError(f'cannot decode a {message.msgtype} on {message.topic}: {exc}') from None
