"""ROS-free rosbag2 writing and crash recovery (MCAP storage, Jazzy metadata version 9).

:class:`BagWriter` wraps :class:`rosbags.rosbag2.Writer` (the well-kept ``rosbags`` library
writes the MCAP records, the schemas with the full message definitions and the RIHS01 type
hashes) and adds what ``ros2 bag record`` does on top of it:

* **Splitting** by duration and by size, rosbag2-style: one bag directory ``<bag>/`` with
  successive storage files ``<bag>_0.mcap``, ``<bag>_1.mcap``, ... and ONE ``metadata.yaml``
  that lists them all in ``relative_file_paths`` and ``files``, so ``ros2 bag info`` shows one
  bag of several files and ``ros2 bag play`` / the rosbags reader play them in order. Each file
  is a complete MCAP (own schemas, channels, chunk index and summary). rosbags' Writer writes
  exactly one file per bag directory, so each split is one rosbags Writer whose storage file
  is renamed from ``<bag>/<bag>.mcap`` to ``<bag>/<bag>_<n>.mcap`` right after it is opened
  (an open file keeps its descriptor across a rename on POSIX); the combined metadata.yaml is
  rewritten (atomically) each time a file is closed, so after a crash it already lists every
  completed file.
* **Compression**: ``file`` (each closed file becomes ``<bag>_<n>.mcap.zstd``), ``message``
  (each message payload zstd-compressed) — both the rosbag2 modes, recorded in metadata.yaml —
  or MCAP chunk compression (``storage_compression=True``, rosbag2's ``zstd_fast`` preset:
  readable by every MCAP reader and Foxglove without rosbag2's compression plugin).
* **Crash safety**: the pending MCAP chunk is closed and the file flushed every
  ``chunk_interval_ns`` of message time (default 1 s), so a killed recorder loses at most
  about one interval (plus what was still queued in its memory). Such a file has no
  summary/footer and the bag may have no metadata.yaml; :func:`recover_bag` (command line:
  ``python -m spine_control.recording recover BAG``) rewrites each unfinished file from its
  complete chunks into a valid MCAP and writes metadata.yaml. Alternatives on a full ROS/MCAP
  install: ``mcap recover in.mcap -o out.mcap`` (the MCAP CLI) followed by
  ``ros2 bag reindex BAG`` (rebuilds metadata.yaml).

Timestamps are ``int`` nanoseconds; payloads are the serialized CDR bytes as the middleware
delivered them (no re-serialization).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

BAG_VERSION = 9
"""rosbag2 metadata version of ROS 2 Jazzy (offered_qos_profiles as a YAML list)."""
STORAGE_IDENTIFIER = 'mcap'
ROS_DISTRO = 'jazzy'
COMPRESSION_MODES = ('none', 'file', 'message')
COMPRESSION_FORMATS = ('zstd',)
DEFAULT_CHUNK_INTERVAL_NS = 1_000_000_000
"""Message-time interval after which the pending chunk is written and flushed, ns."""
RMW_DURATION_INFINITE_NS = 2**63 - 1
_MAX_TIMESTAMP = 2**63 - 1
_SPLIT_NAME = re.compile(r'^(?P<stem>.+)_(?P<index>\d+)\.mcap(?:\.zstd)?$')


class RecordingError(RuntimeError):
    """The bag cannot be written (output exists, bad option, unknown message type, ...)."""


# --------------------------------------------------------------------------- QoS


def qos_time(nanoseconds: int) -> QosTime:
    """A duration as rosbag2 serialises it (infinite = 9223372036 s 854775807 ns)."""
    if nanoseconds >= RMW_DURATION_INFINITE_NS:
        return QosTime(9223372036, 854775807)
    sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def make_qos(
    *,
    history: str = 'keep_last',
    depth: int = 10,
    reliability: str = 'reliable',
    durability: str = 'volatile',
    liveliness: str = 'automatic',
    deadline_ns: int = RMW_DURATION_INFINITE_NS,
    lifespan_ns: int = RMW_DURATION_INFINITE_NS,
    liveliness_lease_duration_ns: int = RMW_DURATION_INFINITE_NS,
    avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """A rosbags :class:`~rosbags.interfaces.Qos` from policy names (case-insensitive).

    Names are those of rmw / rosbag2's metadata (``keep_last``, ``best_effort``,
    ``transient_local``, ``unknown``, ...); an unknown name becomes ``UNKNOWN``.
    """

    def member(enum: Any, name: str) -> Any:
        return enum.__members__.get(name.upper(), enum.UNKNOWN)

    return Qos(
        member(QosHistory, history),
        int(depth),
        member(QosReliability, reliability),
        member(QosDurability, durability),
        qos_time(deadline_ns),
        qos_time(lifespan_ns),
        member(QosLiveliness, liveliness),
        qos_time(liveliness_lease_duration_ns),
        bool(avoid_ros_namespace_conventions),
    )


def qos_yaml(profiles: Sequence[Qos]) -> list[dict[str, Any]]:
    """The version-9 metadata.yaml form of ``offered_qos_profiles`` (a list of dicts)."""
    return [dict(item) for item in dump_qos_v9(list(profiles))]


# --------------------------------------------------------------------------- types


def ensure_type(typestore: Typestore, msgtype: str, search_path: str | None = None) -> None:
    """Make ``msgtype`` (``pkg/msg/Name``) known to ``typestore``.

    Types of the Jazzy typestore are known already; any other type (and its dependencies) is
    read from the ``share/<pkg>/msg/<Name>.msg`` interface files of the ament prefixes
    (``AMENT_PREFIX_PATH`` unless ``search_path`` is given).

    Raises:
        RecordingError: a definition is not found.
    """
    prefixes = (search_path or os.environ.get('AMENT_PREFIX_PATH', '')).split(os.pathsep)
    for _ in range(100):  # each pass registers one missing (dependency) type
        try:
            typestore.generate_msgdef(msgtype, ros_version=2)
            return
        except KeyError as error:
            missing = str(error.args[0]) if error.args else msgtype
        missing = missing if '/msg/' in missing else msgtype
        package, _, name = missing.partition('/msg/')
        for prefix in filter(None, prefixes):
            candidate = Path(prefix) / 'share' / package / 'msg' / f'{name}.msg'
            if candidate.is_file():
                typestore.register(get_types_from_msg(candidate.read_text(), missing))
                break
        else:
            raise RecordingError(f'message type {missing}: no definition in the typestore or '
                                 f'under share/{package}/msg of {prefixes}')
    raise RecordingError(f'message type {msgtype}: dependency resolution did not converge')


# --------------------------------------------------------------------------- writer


@dataclass(frozen=True)
class FileInfo:
    """One closed storage file of a bag (as in metadata.yaml ``files``)."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass
class TopicInfo:
    """A recorded topic: name, type, offered QoS, type hash and total message count."""

    name: str
    msgtype: str
    offered_qos_profiles: list[Qos]
    type_description_hash: str = ''
    message_count: int = 0
    serialization_format: str = 'cdr'


@dataclass
class BagSummary:
    """What a closed bag holds."""

    path: Path
    files: list[FileInfo] = field(default_factory=list)
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    custom_data: dict[str, str] = field(default_factory=dict)
    """metadata.yaml ``custom_data`` (string → string), e.g. the recorder's loss report."""

    @property
    def message_count(self) -> int:
        return sum(info.message_count for info in self.files)

    def format(self) -> str:
        """A short human-readable summary (files and messages per topic)."""
        lines = [f'bag {self.path}: {self.message_count} messages in {len(self.files)} file(s)']
        lines += [f'  {topic.message_count:>9}  {topic.name}  [{topic.msgtype}]'
                  for topic in self.topics.values()]
        return '\n'.join(lines)


class _SplitFileWriter(Writer):
    """A rosbags Writer for storage file ``<bag>/<stem>.mcap`` of an existing bag directory.

    rosbags names its single file ``<dir>/<dir name>.mcap`` and writes ``<dir>/metadata.yaml``;
    here the file is renamed to ``<stem>.mcap`` right after it is created (the open file
    descriptor keeps writing into it) and the per-file metadata goes to a hidden file that
    :class:`BagWriter` removes (it writes the combined metadata.yaml itself).
    """

    def __init__(self, bag_dir: Path, stem: str) -> None:
        super().__init__(bag_dir / stem, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._bag_dir = bag_dir
        self._stem = stem
        self.metapath = bag_dir / f'.{stem}.metadata.yaml'

    def open(self) -> None:
        self._bag_dir.mkdir(mode=0o755, parents=True, exist_ok=True)
        target = self._bag_dir / f'{self._stem}.mcap'
        if target.exists():
            raise RecordingError(f'{target} exists already, not overwriting')
        storage = McapWriter(self._bag_dir, self.compression_mode)
        os.replace(storage.path, target)
        storage.path = target
        self.storage = storage

    @property
    def mcap(self) -> McapWriter:
        assert isinstance(self.storage, McapWriter)
        return self.storage


class BagWriter:
    """Writes one rosbag2 bag (MCAP, metadata v9) with rosbag2-style splitting.

    Not thread-safe: call it from one thread (the recorder's writer thread).

    Args:
        path: bag directory to create (must not exist).
        max_bag_duration_ns: start a new file when a message is this much later than the
            first message of the current file (0 = no split by duration).
        max_bag_size: start a new file when the current one holds this many bytes (MCAP
            bytes written plus the pending chunk; 0 = no split by size).
        compression_mode: 'none', 'file' or 'message' (rosbag2's modes).
        compression_format: 'zstd' (the only format of rosbag2 and rosbags).
        storage_compression: zstd-compress the MCAP chunks (rosbag2's ``zstd_fast`` preset);
            not combinable with ``compression_mode``.
        chunk_interval_ns: close the pending chunk and flush the file after this much message
            time (bounds what a crash loses; 0 = only rosbags' 1 MiB chunks).
        typestore: type definitions (the Jazzy typestore by default; other types are read
            from the ament index by :func:`ensure_type`).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        max_bag_duration_ns: int = 0,
        max_bag_size: int = 0,
        compression_mode: str = 'none',
        compression_format: str = 'zstd',
        storage_compression: bool = False,
        chunk_interval_ns: int = DEFAULT_CHUNK_INTERVAL_NS,
        typestore: Typestore | None = None,
    ) -> None:
        self.path = Path(path)
        if compression_mode not in COMPRESSION_MODES:
            raise RecordingError(f'compression mode: expected one of {COMPRESSION_MODES}, got '
                                 f'{compression_mode!r}')
        if compression_mode != 'none' and compression_format not in COMPRESSION_FORMATS:
            raise RecordingError(f'compression format: expected one of {COMPRESSION_FORMATS}, '
                                 f'got {compression_format!r}')
        if storage_compression and compression_mode != 'none':
            raise RecordingError('storage (chunk) compression and compression mode '
                                 f'{compression_mode!r} exclude each other')
        if max_bag_duration_ns < 0 or max_bag_size < 0 or chunk_interval_ns < 0:
            raise RecordingError('split limits and chunk interval must be >= 0')
        if self.path.exists():
            raise RecordingError(f'output {self.path} exists already, not overwriting')
        self.max_bag_duration_ns = int(max_bag_duration_ns)
        self.max_bag_size = int(max_bag_size)
        self.compression_mode = compression_mode
        self.compression_format = compression_format if compression_mode != 'none' else ''
        self.storage_compression = storage_compression
        self.chunk_interval_ns = int(chunk_interval_ns)
        self.typestore = typestore or get_typestore(Stores.ROS2_JAZZY)
        self.summary = BagSummary(self.path)
        self._order: list[TopicInfo] = []
        self._writer: _SplitFileWriter | None = None
        self._connections: dict[int, Connection] = {}
        self._file_start_ns = _MAX_TIMESTAMP
        self._last_chunk_ns = 0
        self._closed = False
        self.path.mkdir(mode=0o755, parents=True)

    # ------------------------------------------------------------------ topics

    def add_topic(self, name: str, msgtype: str, offered_qos_profiles: Sequence[Qos] = (),
                  serialization_format: str = 'cdr') -> int:
        """Register a topic; returns its id for :meth:`write` (ids count from 0).

        Raises:
            RecordingError: the topic is registered already or its type is unknown.
        """
        if name in self.summary.topics:
            raise RecordingError(f'topic {name} registered twice')
        ensure_type(self.typestore, msgtype)
        info = TopicInfo(name, msgtype, list(offered_qos_profiles),
                         self.typestore.hash_rihs01(msgtype),
                         serialization_format=serialization_format)
        self.summary.topics[name] = info
        self._order.append(info)
        topic_id = len(self._order) - 1
        if self._writer is not None:
            self._connect(topic_id)
        return topic_id

    def _connect(self, topic_id: int) -> None:
        assert self._writer is not None
        info = self._order[topic_id]
        self._connections[topic_id] = self._writer.add_connection(
            info.name,
            info.msgtype,
            typestore=self.typestore,
            serialization_format=info.serialization_format,
            offered_qos_profiles=info.offered_qos_profiles,
        )

    # ------------------------------------------------------------------ writing

    @property
    def file_index(self) -> int:
        """Index ``n`` of the current (or next) storage file ``<bag>_<n>.mcap``."""
        return len(self.summary.files)

    @property
    def current_file(self) -> Path | None:
        """The storage file being written, if one is open."""
        return self._writer.mcap.path if self._writer is not None else None

    def current_size(self) -> int:
        """Bytes of the open file: written to the file plus the pending chunk."""
        if self._writer is None:
            return 0
        storage = self._writer.mcap
        return storage.bio.tell() + storage.chunk.bio.tell()

    def _open_file(self) -> None:
        writer = _SplitFileWriter(self.path, f'{self.path.name}_{self.file_index}')
        if self.compression_mode != 'none':
            writer.set_compression(CompressionMode[self.compression_mode.upper()],
                                   CompressionFormat[self.compression_format.upper()])
        elif self.storage_compression:
            writer.compression_mode = CompressionMode.STORAGE
        writer.open()
        self._writer = writer
        self._connections = {}
        for topic_id in range(len(self._order)):
            self._connect(topic_id)
        self._file_start_ns = _MAX_TIMESTAMP

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized message (opening or splitting files as needed)."""
        if self._closed:
            raise RecordingError('bag is closed')
        if self._writer is not None and self._split_due(timestamp_ns):
            self._close_file()
        if self._writer is None:
            self._open_file()
            self._last_chunk_ns = timestamp_ns
        assert self._writer is not None
        self._writer.write(self._connections[topic_id], timestamp_ns, data)
        self._order[topic_id].message_count += 1
        self._file_start_ns = min(self._file_start_ns, timestamp_ns)
        if self.chunk_interval_ns and timestamp_ns - self._last_chunk_ns >= self.chunk_interval_ns:
            self.flush()
            self._last_chunk_ns = timestamp_ns

    def _split_due(self, timestamp_ns: int) -> bool:
        if self._file_start_ns == _MAX_TIMESTAMP:
            return False  # never split before the first message of a file
        if self.max_bag_duration_ns and (
                timestamp_ns - self._file_start_ns >= self.max_bag_duration_ns):
            return True
        return bool(self.max_bag_size and self.current_size() >= self.max_bag_size)

    def flush(self) -> None:
        """Write the pending chunk (with its message indexes) and flush the file to the OS.

        After this, a crash of the process loses nothing written so far: :func:`recover_bag`
        reads every complete chunk.
        """
        if self._writer is None:
            return
        storage = self._writer.mcap
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()

    def split(self) -> None:
        """Close the current file now; the next message opens ``<bag>_<n+1>.mcap``."""
        if self._writer is not None:
            self._close_file()

    def _close_file(self) -> None:
        writer, self._writer = self._writer, None
        assert writer is not None
        storage_path = writer.mcap.path
        writer.close()
        writer.metapath.unlink(missing_ok=True)
        name = storage_path.name + ('.zstd' if self.compression_mode == 'file' else '')
        count = sum(writer.counts.values())
        start = writer.min_timestamp if count else 0
        duration = max(0, writer.max_timestamp - writer.min_timestamp) if count else 0
        self.summary.files.append(FileInfo(name, start, duration, count))
        write_metadata(self.path, self.summary, self.compression_mode, self.compression_format)

    def close(self) -> BagSummary:
        """Close the open file and write the final metadata.yaml; returns the summary."""
        if self._closed:
            return self.summary
        self._closed = True
        if self._writer is not None:
            self._close_file()
        elif not self.summary.files:
            # Nothing was recorded: an empty but valid bag (one empty file, all topics).
            self._open_file()
            self._close_file()
        return self.summary

    def abort(self) -> None:
        """Stop without writing summary or metadata (the file stays recoverable)."""
        self._closed = True
        if self._writer is not None:
            self.flush()
            self._writer.abort()
            self._writer = None


def write_metadata(bag_dir: Path, summary: BagSummary, compression_mode: str = 'none',
                   compression_format: str = '') -> Path:
    """Write ``<bag_dir>/metadata.yaml`` (version 9, mcap) for ``summary``, atomically."""
    files = summary.files
    counted = [info for info in files if info.message_count]
    start = min((info.starting_time_ns for info in counted), default=0)
    end = max((info.starting_time_ns + info.duration_ns for info in counted), default=0)
    mode = '' if compression_mode == 'none' else compression_mode
    metadata = {
        'rosbag2_bagfile_information': {
            'version': BAG_VERSION,
            'storage_identifier': STORAGE_IDENTIFIER,
            'duration': {'nanoseconds': end - start},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(info.message_count for info in files),
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': topic.name,
                        'type': topic.msgtype,
                        'serialization_format': topic.serialization_format,
                        'offered_qos_profiles': qos_yaml(topic.offered_qos_profiles),
                        'type_description_hash': topic.type_description_hash,
                    },
                    'message_count': topic.message_count,
                }
                for topic in summary.topics.values()
            ],
            'compression_format': compression_format if mode else '',
            'compression_mode': mode,
            'relative_file_paths': [info.path for info in files],
            'files': [
                {
                    'path': info.path,
                    'starting_time': {'nanoseconds_since_epoch': info.starting_time_ns},
                    'duration': {'nanoseconds': info.duration_ns},
                    'message_count': info.message_count,
                }
                for info in files
            ],
            'custom_data': dict(summary.custom_data) or None,
            'ros_distro': ROS_DISTRO,
        }
    }
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    text = StringIO()
    yaml.dump(metadata, text)
    path = bag_dir / 'metadata.yaml'
    tmp = path.with_suffix('.yaml.tmp')
    tmp.write_text(text.getvalue(), 'utf8')
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: str | Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag's metadata.yaml."""
    text = (Path(bag_dir) / 'metadata.yaml').read_text()
    return YAML(typ='safe').load(text)['rosbag2_bagfile_information']


# --------------------------------------------------------------------------- recovery


@dataclass
class RecoveredFile:
    """One storage file examined by :func:`recover_bag`."""

    path: str
    message_count: int
    complete: bool
    """True when the file had its summary/footer (closed cleanly); False when rewritten."""
    lost_bytes: int = 0
    """Bytes after the last complete record (the unfinished chunk), for rewritten files."""


def _split_index(path: Path) -> tuple[int, str]:
    match = _SPLIT_NAME.match(path.name)
    return (int(match.group('index')) if match else -1, path.name)


def _mcap_is_complete(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with path.open('rb') as stream:
            return make_reader(stream).get_summary() is not None
    except Exception:
        return False


def _rewrite_readable(path: Path, keep_original: bool) -> tuple[RecoveredFile, dict[str, Any]]:
    """Copy every complete record of an unfinished MCAP into a new valid file at ``path``.

    Returns the file report and, per topic, (msgtype, encoding, offered QoS text, count,
    first stamp, last stamp).
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapFileWriter

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    compression = ''
    size = path.stat().st_size
    consumed = 0
    with path.open('rb') as stream:
        reader = StreamReader(stream, emit_chunks=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    compression = compression or record.compression
                    for item in breakup_chunk(record):
                        _collect(item, schemas, channels, messages)
                else:
                    _collect(record, schemas, channels, messages)
                consumed = stream.tell()
        except (McapError, EOFError, ValueError, OSError, IndexError, KeyError):
            pass  # the unfinished tail: a record cut short by the crash
    topics: dict[str, Any] = {}
    tmp = path.with_name(path.name + '.recovering')
    with tmp.open('wb') as out:
        writer = McapFileWriter(out, compression=CompressionType.ZSTD if compression == 'zstd'
                                else CompressionType.NONE)
        writer.start(profile='ros2', library='spine_control.recording.recover_bag')
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data)
                      for sid, s in schemas.items()}
        channel_ids = {}
        for cid, channel in channels.items():
            channel_ids[cid] = writer.register_channel(channel.topic, channel.message_encoding,
                                                       schema_ids.get(channel.schema_id, 0),
                                                       dict(channel.metadata))
            schema = schemas.get(channel.schema_id)
            topics[channel.topic] = {
                'type': schema.name if schema else '',
                'encoding': channel.message_encoding,
                'qos': channel.metadata.get('offered_qos_profiles', ''),
                'count': 0, 'start': _MAX_TIMESTAMP, 'end': 0,
            }
        for message in messages:
            channel = channels.get(message.channel_id)
            if channel is None:
                continue
            writer.add_message(channel_ids[message.channel_id], message.log_time, message.data,
                               message.publish_time, message.sequence)
            topic = topics[channel.topic]
            topic['count'] += 1
            topic['start'] = min(topic['start'], message.log_time)
            topic['end'] = max(topic['end'], message.log_time)
        writer.finish()
    if keep_original:
        os.replace(path, path.with_name(path.name + '.damaged'))
    os.replace(tmp, path)
    count = sum(topic['count'] for topic in topics.values())
    return RecoveredFile(path.name, count, False, max(0, size - consumed)), topics


def _collect(record: Any, schemas: dict[int, Any], channels: dict[int, Any],
             messages: list[Any]) -> None:
    from mcap.records import Channel, Message, Schema

    if isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Channel):
        channels[record.id] = record
    elif isinstance(record, Message):
        messages.append(record)


def _complete_file_topics(path: Path) -> dict[str, Any]:
    from mcap.reader import make_reader

    topics: dict[str, Any] = {}
    with path.open('rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        for schema, channel, message in reader.iter_messages():
            topic = topics.setdefault(channel.topic, {
                'type': schema.name if schema else '', 'encoding': channel.message_encoding,
                'qos': channel.metadata.get('offered_qos_profiles', ''),
                'count': 0, 'start': _MAX_TIMESTAMP, 'end': 0})
            topic['count'] += 1
            topic['start'] = min(topic['start'], message.log_time)
            topic['end'] = max(topic['end'], message.log_time)
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            topics.setdefault(channel.topic, {
                'type': schema.name if schema else '', 'encoding': channel.message_encoding,
                'qos': channel.metadata.get('offered_qos_profiles', ''),
                'count': 0, 'start': _MAX_TIMESTAMP, 'end': 0})
    return topics


def recover_bag(path: str | Path, *, keep_original: bool = True) -> list[RecoveredFile]:
    """Make a bag left by a killed recorder readable again; returns what was done per file.

    Every ``*.mcap`` storage file of the bag directory is examined in split order. A file
    with a valid summary (closed cleanly) is kept as it is. A file without one (the recorder
    died while writing it) is read record by record up to the last complete chunk with the
    ``mcap`` package's stream reader, and rewritten as a valid MCAP (same schemas, channels,
    QoS metadata, message bytes and timestamps; the unfinished chunk is lost). The original
    is kept as ``<file>.damaged`` unless ``keep_original`` is False. Finally metadata.yaml is
    (re)written for all files, like ``ros2 bag reindex``, with message counts per topic.
    Compressed files (``*.mcap.zstd``, file mode) listed in an existing metadata.yaml are
    kept with their recorded counts.

    Raises:
        RecordingError: ``path`` is not a directory with storage files.
    """
    bag_dir = Path(path)
    if not bag_dir.is_dir():
        raise RecordingError(f'{bag_dir}: not a bag directory')
    previous: dict[str, Any] = {}
    if (bag_dir / 'metadata.yaml').is_file():
        previous = read_metadata(bag_dir)
    old_files = {item['path']: item for item in previous.get('files', [])}
    old_topics = {item['topic_metadata']['name']: item
                  for item in previous.get('topics_with_message_count', [])}
    custom = dict(previous.get('custom_data') or {})
    storage = sorted((p for p in bag_dir.iterdir()
                      if p.name.endswith('.mcap') or (p.name.endswith('.mcap.zstd')
                                                     and p.name in old_files)),
                     key=_split_index)
    if not storage:
        raise RecordingError(f'{bag_dir}: no .mcap storage files')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    summary = BagSummary(bag_dir, custom_data=custom)
    reports: list[RecoveredFile] = []
    for file_path in storage:
        if file_path.name.endswith('.zstd'):
            item = old_files[file_path.name]
            summary.files.append(FileInfo(file_path.name,
                                          item['starting_time']['nanoseconds_since_epoch'],
                                          item['duration']['nanoseconds'],
                                          item['message_count']))
            reports.append(RecoveredFile(file_path.name, item['message_count'], True))
            continue
        if _mcap_is_complete(file_path):
            topics = _complete_file_topics(file_path)
            report = RecoveredFile(file_path.name, sum(t['count'] for t in topics.values()),
                                   True)
        else:
            report, topics = _rewrite_readable(file_path, keep_original)
        reports.append(report)
        counted = [t for t in topics.values() if t['count']]
        start = min((t['start'] for t in counted), default=0)
        end = max((t['end'] for t in counted), default=0)
        summary.files.append(FileInfo(file_path.name, start, end - start, report.message_count))
        for name, topic in topics.items():
            info = summary.topics.get(name)
            if info is None:
                old = old_topics.get(name, {}).get('topic_metadata', {})
                digest = old.get('type_description_hash', '')
                if not digest:
                    try:
                        digest = typestore.hash_rihs01(topic['type'])
                    except KeyError:
                        digest = ''
                info = TopicInfo(name, topic['type'], parse_qos(topic['qos']), digest,
                                 serialization_format=topic['encoding'] or 'cdr')
                summary.topics[name] = info
            info.message_count += topic['count']
    if previous.get('compression_mode') == 'file':
        # Counts of the compressed files came from the old metadata; topics from it too.
        for name, item in old_topics.items():
            if name not in summary.topics:
                meta = item['topic_metadata']
                summary.topics[name] = TopicInfo(name, meta['type'],
                                                 parse_qos(meta['offered_qos_profiles']),
                                                 meta.get('type_description_hash', ''))
    write_metadata(bag_dir, summary, previous.get('compression_mode') or 'none',
                   previous.get('compression_format') or '')
    return reports


# --------------------------------------------------------------------------- command line


def main(args: Sequence[str] | None = None) -> int:
    """``python -m spine_control.recording recover BAG``: repair a bag of a killed recorder."""
    parser = argparse.ArgumentParser(
        prog='python -m spine_control.recording',
        description='Tools for rosbag2 (MCAP) bags written by bag_recorder.')
    commands = parser.add_subparsers(dest='command', required=True)
    recover = commands.add_parser(
        'recover', help='rewrite unfinished .mcap files from their complete chunks and write '
        'metadata.yaml (for a bag whose recorder was killed)')
    recover.add_argument('bag', type=Path, help='bag directory')
    recover.add_argument('--discard-original', action='store_true',
                         help='do not keep the damaged file as <file>.damaged')
    options = parser.parse_args(args)
    try:
        reports = recover_bag(options.bag, keep_original=not options.discard_original)
    except RecordingError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    for report in reports:
        state = 'complete' if report.complete else (
            f'rewritten from its complete chunks ({report.lost_bytes} bytes of an unfinished '
            'chunk dropped)')
        print(f'{report.path}: {report.message_count} messages, {state}')
    print(f'wrote {options.bag / "metadata.yaml"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
