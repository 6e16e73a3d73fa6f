"""Crash recovery of a bag (:func:`recover_bag`: unfinished MCAP files rewritten from their
complete chunks, metadata.yaml written) and its command line, ``python -m
spine_control.recording recover BAG`` (:func:`main`)."""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from spine_control.recording.metadata import (
    MAX_TIMESTAMP_NS,
    BagSummary,
    FileInfo,
    RecordingError,
    TopicInfo,
    read_metadata,
    write_metadata,
)

_SPLIT_NAME = re.compile(r'^(?P<stem>.+)_(?P<index>\d+)\.mcap(?:\.zstd)?$')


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
                'count': 0, 'start': MAX_TIMESTAMP_NS, 'end': 0,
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
                'count': 0, 'start': MAX_TIMESTAMP_NS, 'end': 0})
            topic['count'] += 1
            topic['start'] = min(topic['start'], message.log_time)
            topic['end'] = max(topic['end'], message.log_time)
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            topics.setdefault(channel.topic, {
                'type': schema.name if schema else '', 'encoding': channel.message_encoding,
                'qos': channel.metadata.get('offered_qos_profiles', ''),
                'count': 0, 'start': MAX_TIMESTAMP_NS, 'end': 0})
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
