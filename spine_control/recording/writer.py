"""ROS-free rosbag2 writing (:class:`BagWriter`): split files, compression, chunks closed
every ``chunk_interval_ns`` so a killed recorder's bag stays recoverable (the package
docstring, :mod:`spine_control.recording`, says how)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from rosbags.interfaces import (
    Connection,
    Qos,
)
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from spine_control.recording.metadata import (
    BAG_VERSION,
    COMPRESSION_FORMATS,
    COMPRESSION_MODES,
    MAX_TIMESTAMP_NS,
    BagSummary,
    FileInfo,
    RecordingError,
    TopicInfo,
    write_metadata,
)

DEFAULT_CHUNK_INTERVAL_NS = 1_000_000_000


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
        self._file_start_ns = MAX_TIMESTAMP_NS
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
        self._file_start_ns = MAX_TIMESTAMP_NS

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
        if self._file_start_ns == MAX_TIMESTAMP_NS:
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
