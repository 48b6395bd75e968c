"""Read a bag folder (or one ``.mcap`` file) robustly: every message that can be read, and why not.

The files are read front to back with the ``mcap`` library's non-seeking reader, chunk by chunk,
so the summary and footer are not needed: a file from a killed recorder reads up to its last
complete chunk. Damage never raises: each damaged place gives one :class:`BagDamageError`
(one line: file, byte offset, reason) in :attr:`Bag.damage`, beside the messages read before it
and, when the record framing survived (a chunk whose checksum or compression is broken), after
it. Only a path that holds no bag at all raises :class:`BagReadError`.

Messages are decoded without ROS from the schema stored in the bag (``mcap_ros2``'s CDR
decoder factory), so a type that is installed nowhere still decodes.
"""
from __future__ import annotations

import contextlib
import io
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Collection, Iterator

from mcap.exceptions import EndOfFile, InvalidMagic, RecordLengthLimitExceeded
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from his_control.core.errors import HisControlError
from his_control.core.yaml_io import YamlError, load_yaml_file
from his_control.recording.bag_writer import CONTEXT_RECORD, METADATA_FILE, BagContext


class BagReadError(HisControlError):
    """The path holds no readable bag at all."""


class BagDamageError(HisControlError):
    """One damaged place in a bag (one line: which file, where, why)."""


class BagDecodeError(HisControlError):
    """A message cannot be decoded with the schema in the bag."""


@dataclass(frozen=True)
class BagMessage:
    """One serialized message and its times (integer nanoseconds)."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0


@dataclass
class TopicInfo:
    """A topic of the bag: type, schema, encoding, offered QoS (YAML text), messages read."""

    name: str
    type_name: str
    schema_encoding: str
    schema_text: str
    message_encoding: str
    offered_qos_profiles: str = ''
    type_hash: str = ''
    count: int = 0


@dataclass
class Bag:
    """What could be read from a bag, and where it was damaged."""

    path: Path
    files: list[Path]
    messages: list[BagMessage]
    topics: dict[str, TopicInfo]
    metadata: dict[str, Any] | None
    context: BagContext
    attachments: dict[str, bytes] = field(default_factory=dict)
    damage: list[BagDamageError] = field(default_factory=list)
    complete_files: int = 0
    _decoders: dict[tuple[str, str], Callable[[bytes], Any]] = field(default_factory=dict,
                                                                     repr=False)
    _undecodable: dict[str, BagDecodeError] = field(default_factory=dict, repr=False)

    @property
    def ok(self) -> bool:
        """True when nothing was damaged and every file was closed properly."""
        return not self.damage and self.complete_files == len(self.files)

    def on(self, topic: str) -> list[BagMessage]:
        """Messages of ``topic`` (with or without the leading slash), in log-time order."""
        names = {topic, '/' + topic.lstrip('/')}
        return [m for m in self.messages if m.topic in names]

    def topic_name(self, topic: str) -> str | None:
        """The bag's spelling of ``topic`` (leading slash or not), None if absent."""
        for name in (topic, '/' + topic.lstrip('/'), topic.lstrip('/')):
            if name in self.topics:
                return name
        return None

    def decode(self, msg: BagMessage) -> Any:
        """Decode one message with its topic's schema; BagDecodeError (one line) if not."""
        info = self.topics.get(msg.topic)
        if info is None:
            raise BagDecodeError(f'{msg.topic}: no such topic in the bag')
        decoder = self._decoder(info)
        try:
            return decoder(msg.data)
        except Exception as exc:  # noqa: BLE001 (the decoder is third-party; one line out)
            raise BagDecodeError(f'{msg.topic} ({info.type_name}): cannot decode a message: '
                                 f'{_one_line(exc)}') from None

    def decoded(self, topic: str) -> list[tuple[int, Any]]:
        """(log time ns, decoded message) of every message of ``topic``."""
        return [(m.log_time_ns, self.decode(m)) for m in self.on(topic)]

    def _decoder(self, info: TopicInfo) -> Callable[[bytes], Any]:
        key = (info.type_name, info.schema_text)
        decoder = self._decoders.get(key)
        if decoder is not None:
            return decoder
        refused = self._undecodable.get(info.name)
        if refused is not None:
            raise refused      # once per topic: the same reason, not a new attempt per message
        try:
            decoder = self._new_decoder(info)
        except BagDecodeError as exc:
            self._undecodable[info.name] = exc
            raise
        self._decoders[key] = decoder
        return decoder

    def _new_decoder(self, info: TopicInfo) -> Callable[[bytes], Any]:
        if info.message_encoding != 'cdr':
            raise BagDecodeError(f'{info.name}: message encoding {info.message_encoding!r} '
                                 'is not cdr')
        if info.schema_encoding != 'ros2msg' or not info.schema_text.strip():
            raise BagDecodeError(f'{info.name} ({info.type_name}): the bag holds no ros2msg '
                                 'schema for this type')
        from mcap_ros2.decoder import DecoderFactory
        # The factory caches by schema id: one id per (type, text) in this bag.
        schema = Schema(id=len(self._decoders) + 1, name=info.type_name, encoding='ros2msg',
                        data=info.schema_text.encode())
        try:
            # The vendored rosidl parser prints its own complaint to stderr before raising:
            # the reason goes into the one-line error instead.
            with contextlib.redirect_stderr(io.StringIO()):
                decoder = DecoderFactory().decoder_for('cdr', schema)
        except Exception as exc:  # noqa: BLE001 (a third-party parser: one line out)
            raise BagDecodeError(f'{info.name} ({info.type_name}): schema does not parse: '
                                 f'{_one_line(exc)}') from None
        if decoder is None:
            raise BagDecodeError(f'{info.name}: no decoder for {info.type_name}')
        return decoder


def _one_line(exc: BaseException) -> str:
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + '...'


def _reason(exc: BaseException) -> str:
    if isinstance(exc, EndOfFile):
        return 'the file ends inside a record (cut short)'
    if isinstance(exc, CRCValidationError):
        return 'chunk checksum mismatch (corrupted bytes)'
    if isinstance(exc, InvalidMagic):
        return 'not an MCAP file (bad magic bytes)'
    if isinstance(exc, struct.error):
        return 'the file ends inside a record (cut short)'
    if isinstance(exc, RecordLengthLimitExceeded):
        return 'a record length runs past the end of the file (corrupted bytes)'
    if isinstance(exc, zlib.error) or 'zstd' in type(exc).__module__.lower() or \
            'zstd' in type(exc).__name__.lower() or 'lz4' in type(exc).__module__.lower():
        return f'chunk cannot be decompressed (corrupted bytes: {_one_line(exc)})'
    return f'unreadable record ({type(exc).__name__}: {_one_line(exc)})'


def _mcap_files(path: Path,
                damage: list[BagDamageError]) -> tuple[list[Path], dict[str, Any] | None]:
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagReadError(f'{path}: no such bag folder or file')
    metadata: dict[str, Any] | None = None
    listed: list[Path] = []
    meta_path = path / METADATA_FILE
    if meta_path.exists():
        try:
            doc = load_yaml_file(meta_path)
            metadata = doc['rosbag2_bagfile_information']
            listed = [path / Path(p).name for p in metadata.get('relative_file_paths') or []]
        except (YamlError, KeyError, TypeError, AttributeError) as exc:
            damage.append(BagDamageError(f'{meta_path}: unreadable ({_one_line(exc)}); '
                                         'reading the .mcap files found instead'))
            metadata = None
    for p in listed:
        if not p.exists():
            damage.append(BagDamageError(f'{p.name}: listed in {METADATA_FILE} but missing'))

    def index(p: Path) -> tuple[int, str]:
        m = re.search(r'_(\d+)\.mcap$', p.name)
        return (int(m.group(1)) if m else -1, p.name)

    found = sorted(path.glob('*.mcap'), key=index)
    files = [p for p in listed if p.exists()] + [p for p in found if p not in listed]
    if not files:
        raise BagReadError(f'{path}: no .mcap files in the folder')
    return files, metadata


class _Records:
    """Records of one file in order; a framing error ends it, a bad chunk is skipped."""

    def __init__(self, path: Path, stream: IO[bytes], damage: list[BagDamageError]) -> None:
        self.path = path
        self.stream = stream
        self.damage = damage
        self.footer = False

    def __iter__(self) -> Iterator[Any]:
        size = self.path.stat().st_size
        reader = StreamReader(self.stream, emit_chunks=True,
                              record_size_limit=max(size, 1))
        records = iter(reader.records)
        while True:
            offset = self.stream.tell()
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 (any parser error here is damage)
                if isinstance(exc, (EndOfFile, struct.error)) and not self.footer:
                    at = f'after byte {offset}' if offset else 'at its start'
                    self.damage.append(BagDamageError(
                        f'{self.path.name}: truncated {at} of {size} (no footer: the writer '
                        'was stopped before closing it, or the file was cut)'))
                else:
                    self.damage.append(BagDamageError(
                        f'{self.path.name}: damaged near byte {offset}: {_reason(exc)}'))
                return
            if isinstance(record, Chunk):
                try:
                    yield from breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # noqa: BLE001 (any codec error: skip this chunk)
                    self.damage.append(BagDamageError(
                        f'{self.path.name}: chunk at byte {offset} skipped: {_reason(exc)}'))
                continue
            if isinstance(record, Footer):
                self.footer = True
            yield record


def read_bag(path: str | Path, topics: Collection[str] | None = None) -> Bag:
    """Read every message of a bag folder or ``.mcap`` file (``topics``: only these).

    Never raises for damage (see :attr:`Bag.damage`); BagReadError when there is no bag.
    """
    path = Path(path)
    damage: list[BagDamageError] = []
    files, metadata = _mcap_files(path, damage)
    wanted = None if topics is None else {'/' + t.lstrip('/') for t in topics} | set(topics)
    messages: list[BagMessage] = []
    infos: dict[str, TopicInfo] = {}
    context_strings: dict[str, str] = {}
    attachments: dict[str, bytes] = {}
    complete = 0
    for file in files:
        schemas: dict[int, Schema] = {}
        channels: dict[int, TopicInfo] = {}
        try:
            stream = open(file, 'rb')  # noqa: SIM115 (closed below)
        except OSError as exc:
            damage.append(BagDamageError(f'{file.name}: cannot open ({_one_line(exc)})'))
            continue
        with stream:
            records = _Records(file, stream, damage)
            for rec in records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    schema = schemas.get(rec.schema_id)
                    info = infos.get(rec.topic)
                    if info is None:
                        info = TopicInfo(
                            rec.topic, schema.name if schema else '',
                            schema.encoding if schema else '',
                            schema.data.decode(errors='replace') if schema else '',
                            rec.message_encoding,
                            rec.metadata.get('offered_qos_profiles', ''),
                            rec.metadata.get('topic_type_hash', ''))
                        infos[rec.topic] = info
                    channels[rec.id] = info
                elif isinstance(rec, Message):
                    info = channels.get(rec.channel_id)
                    if info is None:
                        continue  # a message before its channel: nothing to decode it with
                    if wanted is not None and info.name not in wanted:
                        continue
                    info.count += 1
                    messages.append(BagMessage(info.name, info.type_name, rec.log_time,
                                               rec.publish_time, bytes(rec.data),
                                               rec.sequence))
                elif isinstance(rec, Metadata) and rec.name == CONTEXT_RECORD:
                    context_strings = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    attachments[rec.name] = bytes(rec.data)
            complete += int(records.footer)
    if metadata is not None and not context_strings:
        prefix = CONTEXT_RECORD + '.'
        custom = metadata.get('custom_data') or {}
        context_strings = {k[len(prefix):]: str(v) for k, v in custom.items()
                           if str(k).startswith(prefix)}
    messages.sort(key=lambda m: m.log_time_ns)
    if wanted is not None:
        infos = {k: v for k, v in infos.items() if k in wanted}
    return Bag(path, files, messages, infos, metadata, BagContext.from_strings(context_strings),
               attachments, damage, complete)


def recover_bag(src: str | Path, dst: str | Path) -> Bag:
    """Copy what can be read of ``src`` into a new, properly closed bag at ``dst``.

    The MCAP counterpart of ``ros2 bag reindex``: a bag from a killed recorder (no footer,
    stale metadata.yaml) becomes one that every reader, rosbags included, opens. Returns what
    was read from ``src`` (its :attr:`Bag.damage` says what was lost).
    """
    from his_control.recording.bag_writer import BagWriter

    bag = read_bag(src)
    with BagWriter(dst, context=bag.context) as out:
        qos_by_topic: dict[str, list[dict[str, Any]]] = {}
        if bag.metadata:
            for entry in bag.metadata.get('topics_with_message_count') or []:
                meta = entry.get('topic_metadata', {})
                profiles = meta.get('offered_qos_profiles')
                if isinstance(profiles, list):
                    qos_by_topic[meta.get('name', '')] = profiles
        for info in bag.topics.values():
            out.add_topic(info.name, info.type_name, info.schema_text,
                          qos_by_topic.get(info.name, ()), info.type_hash,
                          info.schema_encoding or 'ros2msg', info.message_encoding or 'cdr')
        for m in bag.messages:
            out.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns, m.sequence)
    return bag


def joint_field(msg: Any, joint: str, field_name: str) -> float | None:
    """``field_name`` ('position', 'velocity', 'effort') of ``joint`` in a decoded JointState,
    or None where the joint or its value is not there (recorded data is read as it is; the
    live nodes check theirs with :func:`his_control.ros.msgs.joint_values`)."""
    names = list(msg.name)
    if joint not in names:
        return None
    values = getattr(msg, field_name)
    i = names.index(joint)
    return float(values[i]) if i < len(values) else None


#: rcl_interfaces/ParameterValue: the field that holds each type's value.
_PARAMETER_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                     5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                     8: 'double_array_value', 9: 'string_array_value'}


def _parameter_value(value: Any) -> Any:
    name = _PARAMETER_FIELDS.get(int(value.type))
    if name is None:
        return None      # PARAMETER_NOT_SET
    v = getattr(value, name)
    return list(v) if isinstance(v, (list, tuple, bytes)) else v


def parameters_at(bag: Bag, node: str, t_ns: int | None = None) -> dict[str, Any]:
    """The parameters of ``node`` (full name, e.g. ``/lqr_controller``) as they were at log
    time ``t_ns`` (None: at the end): those stored in the bag's context when the recorder
    first met the node, changed by every ``/parameter_events`` message recorded up to then.
    Empty when the bag knows nothing of the node. Damaged events are skipped."""
    full = '/' + node.lstrip('/')
    stored = bag.context.node_parameters
    values = dict(stored.get(full) or stored.get(full.lstrip('/')) or {})
    for log_ns, changed, deleted in parameter_changes(bag, full):
        if t_ns is not None and log_ns > t_ns:
            break
        values.update(changed)
        for name in deleted:
            values.pop(name, None)
    return values


def parameter_changes(bag: Bag, node: str) -> list[tuple[int, dict[str, Any], list[str]]]:
    """(log time ns, new or changed values, deleted names) of every recorded
    ``/parameter_events`` message of ``node`` (full name), in log-time order; damaged events
    skipped."""
    full = '/' + node.lstrip('/')
    out: list[tuple[int, dict[str, Any], list[str]]] = []
    if bag.topic_name('/parameter_events') is None:
        return out
    for m in bag.on('/parameter_events'):
        try:
            event = bag.decode(m)
        except BagDecodeError:
            continue
        if '/' + str(event.node).lstrip('/') != full:
            continue
        changed = {str(p.name): _parameter_value(p.value)
                   for p in list(event.new_parameters) + list(event.changed_parameters)}
        out.append((m.log_time_ns, changed, [str(p.name) for p in event.deleted_parameters]))
    return out
