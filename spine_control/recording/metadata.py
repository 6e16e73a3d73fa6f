"""The bag format: metadata.yaml (rosbag2 version 9, MCAP storage) and the QoS profiles it
records, ROS-free."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9
from ruamel.yaml import YAML

BAG_VERSION = 9
"""rosbag2 metadata version of ROS 2 Jazzy (offered_qos_profiles as a YAML list)."""
STORAGE_IDENTIFIER = 'mcap'
ROS_DISTRO = 'jazzy'
COMPRESSION_MODES = ('none', 'file', 'message')
COMPRESSION_FORMATS = ('zstd',)

RMW_DURATION_INFINITE_NS = 2**63 - 1
MAX_TIMESTAMP_NS = 2**63 - 1
"""Above every message time, ns (int64 maximum): a running minimum's start value."""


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
