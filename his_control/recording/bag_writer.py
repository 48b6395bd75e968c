"""A rosbag2-layout bag writer: a folder with ``metadata.yaml`` and ``.mcap`` files.

No ROS here: the caller hands over the topic, its type name (``sensor_msgs/msg/JointState``),
the full ``ros2msg`` schema text (:mod:`his_control.recording.schemas`), the serialized CDR
bytes and two integer-nanosecond times (log = received, publish = sent).

Layout, as ``ros2 bag record -s mcap`` in Jazzy writes it (rosbag2_storage ``yaml.hpp``,
metadata version 9; ``rosbag2_storage_mcap`` ``mcap_storage.cpp``)::

    <folder>/metadata.yaml          rosbag2_bagfile_information, version 9
    <folder>/<folder>_0.mcap        profile ros2; schemas ros2msg; messages cdr
    <folder>/<folder>_1.mcap        after a split (size or duration)

Each MCAP channel carries ``offered_qos_profiles`` (YAML text) and ``topic_type_hash``; each
file ends with a ``rosbag2`` Metadata record holding the bag's metadata (``serialized_metadata``)
as rosbag2 writes it. The bag's context (description, node parameters, model files, package
version) goes into every file as a ``his_control`` Metadata record, the model files also as
attachments, and into ``metadata.yaml`` under ``custom_data``.

What a killed writer leaves: ``metadata.yaml`` is written when the bag opens and rewritten on
every split, context change, close and at most every ``metadata_interval_ns`` of log time, so
it exists but its counts may lag. The last ``.mcap`` file has no summary or footer; every chunk
written before the kill is complete and readable (chunks are written when they reach
``chunk_size_bytes`` or are ``chunk_interval_ns`` old), only the chunk being filled is lost.
:func:`his_control.recording.bag_reader.read_bag` reads such a bag and says it was truncated.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Mapping, Sequence

import yaml
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from his_control import __version__
from his_control.core.errors import HisControlError
from his_control.core.units import NS

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
CONTEXT_RECORD = 'his_control'
#: rmw's "infinite" duration as rosbag2 writes it (RMW_DURATION_INFINITE).
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}


class BagWriteError(HisControlError):
    """The bag cannot be written (folder in use, unknown topic, type clash, I/O error)."""


def qos_profile(reliability: str = 'reliable', durability: str = 'volatile',
                history: str = 'keep_last', depth: int = 10,
                deadline_ns: int | None = None, lifespan_ns: int | None = None,
                liveliness: str = 'automatic', lease_ns: int | None = None,
                avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile in the metadata-version-9 form (policy names, sec/nsec).

    A duration of None is rmw's infinite duration.
    """
    def dur(ns: int | None) -> dict[str, int]:
        return dict(INFINITE) if ns is None else {'sec': ns // NS, 'nsec': ns % NS}

    return {'history': history, 'depth': int(depth), 'reliability': reliability,
            'durability': durability, 'deadline': dur(deadline_ns),
            'lifespan': dur(lifespan_ns), 'liveliness': liveliness,
            'liveliness_lease_duration': dur(lease_ns),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


@dataclass(frozen=True)
class WriterOptions:
    """How files are chunked, compressed and split. Sizes in bytes, times in nanoseconds."""

    compression: str = 'zstd'
    chunk_size_bytes: int = 1 << 20
    chunk_interval_ns: int = NS
    max_file_size_bytes: int = 0
    max_file_duration_ns: int = 0
    metadata_interval_ns: int = 5 * NS

    def __post_init__(self) -> None:
        if self.compression not in _COMPRESSION:
            raise BagWriteError(f'compression {self.compression!r}: use one of '
                                f'{", ".join(_COMPRESSION)}')
        for name in ('chunk_size_bytes', 'chunk_interval_ns', 'max_file_size_bytes',
                     'max_file_duration_ns', 'metadata_interval_ns'):
            if getattr(self, name) < 0:
                raise BagWriteError(f'{name} must not be negative')
        if self.chunk_size_bytes == 0:
            raise BagWriteError('chunk_size_bytes must be positive')


@dataclass(frozen=True)
class BagContext:
    """What a bag needs to be understood later, besides its messages."""

    description: str = ''
    node_parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    models: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, str] = field(default_factory=dict)
    version: str = __version__

    def as_strings(self) -> dict[str, str]:
        """Flat string pairs (MCAP Metadata record, rosbag2 custom_data)."""
        out = {'version': self.version, 'description': self.description,
               'node_parameters': json.dumps(self.node_parameters, sort_keys=True,
                                             default=str)}
        for name, text in self.models.items():
            out[f'model.{name}'] = text
        out.update({str(k): str(v) for k, v in self.extra.items()})
        return out

    @staticmethod
    def from_strings(data: Mapping[str, str]) -> BagContext:
        """Inverse of :meth:`as_strings` (unknown keys go to ``extra``)."""
        try:
            params = json.loads(data.get('node_parameters', '{}') or '{}')
        except ValueError:
            params = {}
        models = {k[len('model.'):]: v for k, v in data.items() if k.startswith('model.')}
        extra = {k: v for k, v in data.items() if not k.startswith('model.') and k not in (
            'version', 'description', 'node_parameters')}
        return BagContext(data.get('description', ''), params, models, extra,
                          data.get('version', ''))


@dataclass
class _Topic:
    name: str
    type_name: str
    schema_text: str
    schema_encoding: str
    serialization_format: str
    offered_qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0


@dataclass
class _File:
    path: Path
    stream: IO[bytes]
    mcap: Writer
    start_ns: int | None = None
    end_ns: int | None = None
    count: int = 0
    schema_ids: dict[str, int] = field(default_factory=dict)
    channel_ids: dict[str, int] = field(default_factory=dict)
    chunk_first_ns: int | None = None
    closed: bool = False


class BagWriter:
    """Writes one bag folder; a context manager that closes it (footer, metadata.yaml)."""

    def __init__(self, folder: str | os.PathLike[str], options: WriterOptions | None = None,
                 context: BagContext | None = None, t_ns: int = 0) -> None:
        """Create ``folder`` (it must not hold a bag yet) and open its first file.

        ``t_ns`` is the time stamped on the context attachments (create/log time).
        """
        self.folder = Path(folder)
        self.options = options or WriterOptions()
        self.context = context or BagContext()
        self._context_ns = t_ns
        if self.folder.exists() and (any(self.folder.glob('*.mcap')) or
                                     (self.folder / METADATA_FILE).exists()):
            raise BagWriteError(f'{self.folder} already holds a bag: choose another folder')
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagWriteError(f'cannot create bag folder {self.folder}: {exc}') from None
        self.topics: dict[str, _Topic] = {}
        self.files: list[_File] = []
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._metadata_ns: int | None = None
        self._closed = False
        self._open_file()
        self.write_metadata()

    # --- topics and messages --------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, schema_text: str,
                  offered_qos: Sequence[Mapping[str, Any]] = (), type_hash: str = '',
                  schema_encoding: str = 'ros2msg', serialization_format: str = 'cdr') -> None:
        """Declare a topic (once; again with the same type is a no-op)."""
        known = self.topics.get(topic)
        if known is not None:
            if known.type_name != type_name:
                raise BagWriteError(f'topic {topic} is already recorded as {known.type_name}, '
                                    f'not {type_name}')
            return
        self.topics[topic] = _Topic(topic, type_name, schema_text, schema_encoding,
                                    serialization_format, [dict(q) for q in offered_qos],
                                    type_hash)
        self._register(self.files[-1], self.topics[topic])
        self.write_metadata()

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message of a declared topic."""
        if self._closed:
            raise BagWriteError('the bag is closed')
        info = self.topics.get(topic)
        if info is None:
            raise BagWriteError(f'topic {topic} was not added to the bag')
        f = self.files[-1]
        opt = self.options
        if (opt.max_file_duration_ns and f.start_ns is not None
                and log_time_ns - f.start_ns >= opt.max_file_duration_ns):
            f = self.split()
        before = f.stream.tell()
        try:
            f.mcap.add_message(f.channel_ids[topic], log_time_ns, data,
                               log_time_ns if publish_time_ns is None else publish_time_ns,
                               sequence & 0xFFFFFFFF)
        except OSError as exc:
            raise BagWriteError(f'cannot write {f.path}: {exc}') from None
        # A size-full chunk was written by add_message when the stream moved: this message
        # went with it, the next chunk starts empty.
        if f.stream.tell() != before:
            f.chunk_first_ns = None
        elif f.chunk_first_ns is None:
            f.chunk_first_ns = log_time_ns
        info.count += 1
        f.count += 1
        self.message_count += 1
        f.start_ns = log_time_ns if f.start_ns is None else min(f.start_ns, log_time_ns)
        f.end_ns = log_time_ns if f.end_ns is None else max(f.end_ns, log_time_ns)
        self.start_ns = f.start_ns if self.start_ns is None else min(self.start_ns, f.start_ns)
        self.end_ns = f.end_ns if self.end_ns is None else max(self.end_ns, f.end_ns)
        self.tick(log_time_ns)
        if opt.max_file_size_bytes and f.stream.tell() >= opt.max_file_size_bytes:
            self.split()

    def write_message(self, topic: str, type_name: str, schema_text: str, data: bytes,
                      log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Declare the topic if new, then write the message."""
        if topic not in self.topics:
            self.add_topic(topic, type_name, schema_text)
        self.write(topic, data, log_time_ns, publish_time_ns)

    def tick(self, now_ns: int) -> None:
        """Write the chunk in progress once it is ``chunk_interval_ns`` old; refresh metadata.

        Call it now and then when no messages come (the recorder does, on a timer), so that
        a killed process loses at most one interval of data.
        """
        if self._closed:
            return
        f = self.files[-1]
        opt = self.options
        if (opt.chunk_interval_ns and f.chunk_first_ns is not None
                and now_ns - f.chunk_first_ns >= opt.chunk_interval_ns):
            self.flush()
        if opt.metadata_interval_ns:
            if self._metadata_ns is None:
                self._metadata_ns = now_ns
            elif now_ns - self._metadata_ns >= opt.metadata_interval_ns:
                self.flush()
                self.write_metadata(now_ns)

    def flush(self) -> None:
        """Write the chunk in progress and hand everything to the operating system."""
        f = self.files[-1]
        try:
            f.mcap.flush()
        except OSError as exc:
            raise BagWriteError(f'cannot write {f.path}: {exc}') from None
        f.chunk_first_ns = None

    # --- context, files, metadata ---------------------------------------------------------
    def set_context(self, context: BagContext, t_ns: int = 0) -> None:
        """Replace the bag's context: stored in the open file now and in every later one."""
        self.context = context
        self._context_ns = t_ns
        if not self._closed:
            self._write_context(self.files[-1])
            self.write_metadata()

    def split(self) -> _File:
        """Close the current file and continue in a new one."""
        self._close_file(self.files[-1])
        f = self._open_file()
        self.write_metadata()
        return f

    def close(self) -> None:
        """Finish the last file (summary, footer) and write the final metadata.yaml."""
        if self._closed:
            return
        self._close_file(self.files[-1])
        self._closed = True
        self.write_metadata()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def bytes_written(self) -> int:
        """Bytes in the bag's files so far (the chunk being filled not counted)."""
        total = 0
        for f in self.files:
            try:
                total += f.stream.tell() if not f.closed else f.path.stat().st_size
            except (OSError, ValueError):
                pass
        return total

    def _open_file(self) -> _File:
        path = self.folder / f'{self.folder.name}_{len(self.files)}.mcap'
        try:
            stream = open(path, 'wb')  # noqa: SIM115 (closed in _close_file)
        except OSError as exc:
            raise BagWriteError(f'cannot create {path}: {exc}') from None
        opt = self.options
        mcap = Writer(stream, chunk_size=opt.chunk_size_bytes,
                      compression=_COMPRESSION[opt.compression])
        mcap.start(profile='ros2', library=f'his_control {__version__}; {LIBRARY_IDENTIFIER}')
        f = _File(path, stream, mcap)
        self.files.append(f)
        for topic in self.topics.values():
            self._register(f, topic)
        self._write_context(f)
        return f

    def _register(self, f: _File, topic: _Topic) -> None:
        sid = f.schema_ids.get(topic.type_name)
        if sid is None:
            sid = f.mcap.register_schema(topic.type_name, topic.schema_encoding,
                                         topic.schema_text.encode())
            f.schema_ids[topic.type_name] = sid
        qos_text = yaml.safe_dump(topic.offered_qos, sort_keys=False).strip() \
            if topic.offered_qos else ''
        f.channel_ids[topic.name] = f.mcap.register_channel(
            topic.name, topic.serialization_format, sid,
            {'offered_qos_profiles': qos_text, 'topic_type_hash': topic.type_hash})

    def _write_context(self, f: _File) -> None:
        ctx = self.context
        f.mcap.add_metadata(CONTEXT_RECORD, ctx.as_strings())
        for name, text in ctx.models.items():
            f.mcap.add_attachment(self._context_ns, self._context_ns, f'model/{name}',
                                  'application/yaml', text.encode())

    def _close_file(self, f: _File) -> None:
        if f.closed:
            return
        try:
            f.mcap.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
                self.metadata(), sort_keys=False)})
            f.mcap.finish()
            f.stream.close()
        except OSError as exc:
            raise BagWriteError(f'cannot finish {f.path}: {exc}') from None
        f.closed = True

    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping (metadata version 9)."""
        start = self.start_ns or 0
        # (start_ns and end_ns are set together, by the first write.)
        duration = 0
        if self.start_ns is not None and self.end_ns is not None:
            duration = self.end_ns - self.start_ns
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': int(duration)},
            'starting_time': {'nanoseconds_since_epoch': int(start)},
            'message_count': self.message_count,
            'topics_with_message_count': [{
                'topic_metadata': {
                    'name': t.name, 'type': t.type_name,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': [dict(q) for q in t.offered_qos],
                    'type_description_hash': t.type_hash,
                },
                'message_count': t.count,
            } for t in self.topics.values()],
            # rosbag2's own (file or message) compression: none; MCAP compresses its chunks.
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [f.path.name for f in self.files],
            'files': [{
                'path': f.path.name,
                'starting_time': {'nanoseconds_since_epoch': int(f.start_ns or 0)},
                'duration': {'nanoseconds': int((f.end_ns or 0) - (f.start_ns or 0))},
                'message_count': f.count,
            } for f in self.files],
            'custom_data': {f'{CONTEXT_RECORD}.{k}': v
                            for k, v in self.context.as_strings().items()},
            'ros_distro': ROS_DISTRO,
        }

    def write_metadata(self, now_ns: int | None = None) -> None:
        """Write metadata.yaml atomically (a reader never sees half a file)."""
        text = yaml.safe_dump({'rosbag2_bagfile_information': self.metadata()},
                              sort_keys=False, allow_unicode=True)
        path = self.folder / METADATA_FILE
        tmp = path.with_suffix('.yaml.tmp')
        try:
            tmp.write_text(text)
            os.replace(tmp, path)
        except OSError as exc:
            raise BagWriteError(f'cannot write {path}: {exc}') from None
        if now_ns is not None:
            self._metadata_ns = now_ns

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
