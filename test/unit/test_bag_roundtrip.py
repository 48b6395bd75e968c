"""Bags written by BagWriter, read back by independent readers (rosbags, mcap_ros2) and ours.

Messages are real CDR, serialized by rosbags' Jazzy type store (no ROS needed); schemas come
from the ``.msg`` files the wheels install. Damage (truncation, flipped bytes, a killed writer)
must give one-line errors and every message before the damage.
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from his_control.core.units import NS
from his_control.core.errors import HisControlError
from his_control.recording.bag_reader import (BagDamageError, BagDecodeError, BagReadError,
                                              read_bag, recover_bag)
from his_control.recording.bag_writer import (BagContext, BagWriteError, BagWriter,
                                              WriterOptions, qos_profile)
from his_control.recording.playback import (bag_time_ns, offered_reliability_durability, plan,
                                            wall_target_ns)
from his_control.recording.schemas import (SchemaError, definition_path, full_schema,
                                           type_hash)

TS = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
FP = 'sensor_msgs/msg/FluidPressure'
V3 = 'geometry_msgs/msg/Vector3Stamped'
DA = 'diagnostic_msgs/msg/DiagnosticArray'
T0 = 1_700_000_000 * NS


def _header(t_ns: int, frame: str) -> Any:
    Time = TS.types['builtin_interfaces/msg/Time']
    Header = TS.types['std_msgs/msg/Header']
    return Header(stamp=Time(sec=t_ns // NS, nanosec=t_ns % NS), frame_id=frame)


def _make(type_name: str, i: int, rng: np.random.Generator) -> Any:
    t = T0 + i * 1_000_000
    if type_name == JS:
        return TS.types[JS](header=_header(t, 'rig'), name=['roll', 'his_piston'],
                            position=rng.normal(size=2), velocity=rng.normal(size=2),
                            effort=rng.normal(size=2))
    if type_name == FP:
        return TS.types[FP](header=_header(t, 'p1'), fluid_pressure=2e5 + rng.normal(),
                            variance=0.0)
    if type_name == V3:
        V = TS.types['geometry_msgs/msg/Vector3']
        return TS.types[V3](header=_header(t, 'lvdt'), vector=V(x=rng.normal(), y=0.0, z=0.0))
    S = TS.types['diagnostic_msgs/msg/DiagnosticStatus']
    KV = TS.types['diagnostic_msgs/msg/KeyValue']
    return TS.types[DA](header=_header(t, ''), status=[S(
        level=b'\x00'[0], name='rig', message=f'sample {i}', hardware_id='sim',
        values=[KV(key='i', value=str(i))])])


TOPICS = {'/sim/truth': JS, '/his/pressure/p1': FP, '/lvdt/left/raw': V3, '/diagnostics': DA}


def write_bag(folder: Path, n: int = 300, seed: int = 7,
              options: WriterOptions | None = None, close: bool = True
              ) -> tuple[BagWriter, list[tuple[str, int, int, bytes]]]:
    """A bag with ``n`` messages round-robin on TOPICS; returns what was written."""
    rng = np.random.default_rng(seed)
    ctx = BagContext('round trip', {'/sim_rig': {'drop.mode': 'step', 'lever_arm_m': 0.5}},
                     {'models/paper_t0.yaml': 'num: [-97.64, 10630.0]\n'})
    w = BagWriter(folder, options or WriterOptions(chunk_size_bytes=2048), ctx, T0)
    for topic, type_name in TOPICS.items():
        w.add_topic(topic, type_name, full_schema(type_name),
                    [qos_profile('best_effort' if 'lvdt' in topic else 'reliable')],
                    type_hash(type_name))
    written = []
    names = list(TOPICS)
    for i in range(n):
        topic = names[i % len(names)]
        data = bytes(TS.serialize_cdr(_make(TOPICS[topic], i, rng), TOPICS[topic]))
        log = T0 + i * 1_000_000
        w.write(topic, data, log, log - 250_000)
        written.append((topic, log, log - 250_000, data))
    if close:
        w.close()
    return w, written


def test_rosbags_reads_every_message(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _, written = write_bag(bag)
    with Reader(bag) as reader:
        assert reader.message_count == len(written)
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        got = [(c.topic, t, raw) for c, t, raw in reader.messages()]
        for c in reader.connections:
            qos = c.ext.offered_qos_profiles[0]
            assert qos.reliability.name.lower() == ('best_effort' if 'lvdt' in c.topic
                                                    else 'reliable')
    assert [(t, log) for t, log, _, _ in written] == [(t, log) for t, log, _ in got]
    assert all(bytes(raw) == data for (_, _, raw), (*_, data) in zip(got, written))
    # Values survive: deserialize with rosbags and compare with a fresh serialization.
    first = TS.deserialize_cdr(got[0][2], JS)
    assert first.name == ['roll', 'his_piston'] and first.header.stamp.sec == T0 // NS


def test_mcap_ros2_decodes_every_message_with_the_bag_schemas(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _, written = write_bag(bag)
    got = []
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, channel, message, ros_msg in reader.iter_decoded_messages():
                got.append((channel.topic, schema.name, message.log_time,
                            message.publish_time, ros_msg))
    assert [(t, lg, pb) for t, lg, pb, _ in written] == [(t, lg, pb) for t, _, lg, pb, _ in got]
    assert all(TOPICS[t] == s for t, s, *_ in got)
    rng = np.random.default_rng(7)
    expected = _make(JS, 0, rng)
    assert list(got[0][4].position) == pytest.approx(list(expected.position), abs=0.0)
    assert got[3][4].status[0].values[0].value == '3'


def test_own_reader_matches_and_holds_the_context(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _, written = write_bag(bag)
    data = read_bag(bag)
    assert data.ok and data.complete_files == len(data.files)
    assert [(m.topic, m.log_time_ns, m.publish_time_ns, m.data) for m in data.messages] == \
        written
    assert data.context.description == 'round trip'
    assert data.context.node_parameters['/sim_rig']['lever_arm_m'] == 0.5
    assert data.context.models['models/paper_t0.yaml'].startswith('num:')
    assert data.attachments['model/models/paper_t0.yaml'].startswith(b'num:')
    truth = data.decoded('sim/truth')
    assert len(truth) == 75 and list(truth[0][1].name) == ['roll', 'his_piston']


def test_metadata_yaml_has_what_ros2_bag_info_reads(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    w, written = write_bag(bag, options=WriterOptions(chunk_size_bytes=2048,
                                                      max_file_size_bytes=5_000))
    assert len(w.files) >= 3, 'the size split must have made several files'
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    # Every key rosbag2_storage's YAML decoder reads for metadata version 9 (yaml.hpp).
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['message_count'] == len(written)
    assert info['starting_time']['nanoseconds_since_epoch'] == written[0][1]
    assert info['duration']['nanoseconds'] == written[-1][1] - written[0][1]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['ros_distro'] == 'jazzy'
    assert all(isinstance(v, str) for v in info['custom_data'].values())
    assert info['custom_data']['his_control.description'] == 'round trip'
    files = info['files']
    assert [f['path'] for f in files] == info['relative_file_paths']
    assert all((bag / p).exists() for p in info['relative_file_paths'])
    assert sum(f['message_count'] for f in files) == len(written)
    assert files[0]['starting_time']['nanoseconds_since_epoch'] == written[0][1]
    for f in files:
        assert set(f) == {'path', 'starting_time', 'duration', 'message_count'}
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == set(TOPICS)
    for name, entry in topics.items():
        meta = entry['topic_metadata']
        assert meta['type'] == TOPICS[name] and meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'] == TS.hash_rihs01(TOPICS[name])
        (profile,) = meta['offered_qos_profiles']       # v9: a YAML list, policies by name
        assert set(profile) == {'history', 'depth', 'reliability', 'durability', 'deadline',
                                'lifespan', 'liveliness', 'liveliness_lease_duration',
                                'avoid_ros_namespace_conventions'}
        assert profile['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
        assert entry['message_count'] == sum(1 for t, *_ in written if t == name)
    # Inside each file: channels carry the QoS text and type hash; a 'rosbag2' record the
    # bag's metadata, as rosbag2_storage_mcap writes them.
    with open(bag / info['relative_file_paths'][0], 'rb') as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert reader.get_header().profile == 'ros2'
        for ch in summary.channels.values():
            assert yaml.safe_load(ch.metadata['offered_qos_profiles'])[0]['history'] == \
                'keep_last'
            assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert yaml.safe_load(records['rosbag2']['serialized_metadata'])['version'] == 9
    assert records['his_control']['description'] == 'round trip'


def test_split_by_duration(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    w, written = write_bag(bag, n=400, options=WriterOptions(max_file_duration_ns=100_000_000))
    assert len(w.files) == 4        # 400 messages 1 ms apart, a new file every 100 ms
    with Reader(bag) as reader:
        assert reader.message_count == 400 and sum(1 for _ in reader.messages()) == 400
    assert [m.log_time_ns for m in read_bag(bag).messages] == [lg for _, lg, _, _ in written]


def _check_one_line(damage: list[BagDamageError]) -> None:
    assert damage
    for d in damage:
        assert isinstance(d, HisControlError) and '\n' not in str(d)


@pytest.mark.parametrize('keep', [0.3, 0.7, 0.995])
def test_truncated_file_gives_one_line_and_the_messages_before(tmp_path: Path,
                                                               keep: float) -> None:
    bag = tmp_path / 'bag'
    _, written = write_bag(bag, n=400)
    f = next(bag.glob('*.mcap'))
    raw = f.read_bytes()
    f.write_bytes(raw[:int(len(raw) * keep)])
    data = read_bag(bag)
    _check_one_line(data.damage)
    assert 'truncated' in str(data.damage[0])
    got = [(m.topic, m.log_time_ns, m.publish_time_ns, m.data) for m in data.messages]
    assert 0 < len(got) <= len(written)
    assert got == written[:len(got)], 'what is read is exactly the start of what was written'
    if keep < 0.9:
        assert len(got) < len(written)
    # Recovered into a closed bag, the independent reader opens it again.
    out = tmp_path / 'recovered'
    recover_bag(bag, out)
    with Reader(out) as reader:
        assert reader.message_count == len(got)


def test_corrupted_chunk_is_skipped_with_one_line(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _, written = write_bag(bag, n=400)
    f = next(bag.glob('*.mcap'))
    with open(f, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 4
    bad = chunks[2]
    raw = bytearray(f.read_bytes())
    middle = bad.chunk_start_offset + bad.chunk_length // 2
    for k in range(middle, middle + 16):
        raw[k] ^= 0x5A
    f.write_bytes(bytes(raw))
    data = read_bag(bag)
    _check_one_line(data.damage)
    assert 'corrupted' in str(data.damage[0])
    times = {m.log_time_ns for m in data.messages}
    before = [w for w in written if w[1] < bad.message_start_time]
    assert all(w[1] in times for w in before), 'every message before the damage is read'
    lost = [w for w in written if bad.message_start_time <= w[1] <= bad.message_end_time]
    assert lost and len(data.messages) == len(written) - len(lost)


def test_garbage_and_missing_paths(tmp_path: Path) -> None:
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'this is no mcap file at all' * 10)
    data = read_bag(junk)
    _check_one_line(data.damage)
    assert not data.messages and 'not an MCAP file' in str(data.damage[0])
    with pytest.raises(BagReadError):
        read_bag(tmp_path / 'nowhere')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagReadError, match='no .mcap'):
        read_bag(tmp_path / 'empty')


def test_killed_writer_leaves_metadata_and_complete_chunks(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    w, written = write_bag(bag, n=300, close=False, options=WriterOptions(
        chunk_size_bytes=1 << 20, chunk_interval_ns=50_000_000))
    last_flush = max(lg for _, lg, _, _ in written) - 50_000_000
    w.files[-1].stream.flush()      # what the OS has when the process dies (no footer)
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
    assert doc['rosbag2_bagfile_information']['relative_file_paths'] == ['bag_0.mcap']
    data = read_bag(bag)
    _check_one_line(data.damage)
    assert 'no footer' in str(data.damage[0])
    assert data.context.description == 'round trip'
    # Chunks go out 50 ms after their first message: all but the last 50 ms are on disk.
    assert all(m.log_time_ns <= written[len(data.messages) - 1][1] for m in data.messages)
    assert data.messages[-1].log_time_ns >= last_flush - 1_000_000
    w.files[-1].stream.close()


def test_unknown_type_decodes_from_the_bag_schema(tmp_path: Path) -> None:
    schema = ('his_test_msgs/Inner inner\nfloat64[] samples\nstring label\n'
              '================================================================================\n'
              'MSG: his_test_msgs/Inner\nint32 count\nfloat64 value\n')
    name = 'his_test_msgs/msg/Sample'
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema, name))
    msg = store.types[name](inner=store.types['his_test_msgs/msg/Inner'](count=3, value=2.5),
                            samples=np.array([1.0, 2.0]), label='x')
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.write_message('/custom', name, schema, bytes(store.serialize_cdr(msg, name)), T0)
        w.write_message('/opaque', 'nowhere_msgs/msg/Blob', '', b'\x00\x01\x00\x00', T0 + 1)
    with pytest.raises(SchemaError, match='nowhere_msgs'):
        full_schema('nowhere_msgs/msg/Blob')
    data = read_bag(bag)
    assert data.ok and len(data.messages) == 2
    decoded = data.decode(data.on('/custom')[0])
    assert (decoded.inner.count, decoded.inner.value, decoded.label) == (3, 2.5, 'x')
    with pytest.raises(BagDecodeError, match='no ros2msg schema') as err:
        data.decode(data.on('/opaque')[0])
    assert '\n' not in str(err.value)
    # rosbags reads it too once the bag's own definitions are registered.
    with Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        store2 = get_typestore(Stores.EMPTY)
        store2.register(get_types_from_msg(conns['/custom'].msgdef.data, name))
        _, _, raw = next(iter(reader.messages(connections=[conns['/custom']])))
        assert store2.deserialize_cdr(raw, name).inner.count == 3


def test_schema_text_and_hashes() -> None:
    text = full_schema(JS)
    assert text.startswith(definition_path(JS).read_text())
    sections = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert sections == ['MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    assert text.count('=' * 80) == 2
    assert full_schema('sensor_msgs/JointState') == text
    # The ros2msg text parses into the same types as rosbags' own store (independent check).
    parsed = get_types_from_msg(full_schema(DA), DA)
    assert set(parsed) == {DA, 'diagnostic_msgs/msg/DiagnosticStatus',
                           'diagnostic_msgs/msg/KeyValue', 'std_msgs/msg/Header',
                           'builtin_interfaces/msg/Time'}
    for t in (JS, FP, V3, DA, 'rosgraph_msgs/msg/Clock'):
        assert type_hash(t) == TS.hash_rihs01(t)
    with pytest.raises(SchemaError, match='pkg/msg/Type'):
        full_schema('not a type')


def test_writer_refuses_misuse(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic('/a', JS, full_schema(JS))
        with pytest.raises(BagWriteError, match='already recorded as'):
            w.add_topic('/a', FP, full_schema(FP))
        with pytest.raises(BagWriteError, match='not added'):
            w.write('/b', b'', T0)
    with pytest.raises(BagWriteError, match='already holds a bag'):
        BagWriter(bag)
    with pytest.raises(BagWriteError, match='closed'):
        w.write('/a', b'', T0)
    with pytest.raises(BagWriteError, match='compression'):
        WriterOptions(compression='gzip')
    shutil.rmtree(bag)


def test_replay_plan_selects_renames_and_times(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    write_bag(bag, n=40)
    msgs = read_bag(bag).messages
    items = plan(msgs, topics=['sim/truth', '/lvdt/left/raw'], remaps={'sim/truth': 'replay'},
                 start_offset_ns=10_000_000)
    assert {i.topic for i in items} == {'replay', '/lvdt/left/raw'}
    assert min(i.log_time_ns for i in items) >= T0 + 10_000_000
    assert [i.log_time_ns for i in items] == sorted(i.log_time_ns for i in items)
    assert not any(i.source_topic == '/diagnostics'
                   for i in plan(msgs, exclude_regex='/diag.*'))
    assert wall_target_ns(T0 + 2 * NS, T0, 100, 4.0) == 100 + NS // 2
    assert bag_time_ns(100 + NS // 2, T0, 100, 4.0) == T0 + 2 * NS
    assert offered_reliability_durability('') == ('reliable', 'volatile')
    assert offered_reliability_durability(yaml.safe_dump([qos_profile('best_effort')])) == \
        ('best_effort', 'volatile')
    assert offered_reliability_durability('- {reliability: 1, durability: 1}') == \
        ('reliable', 'transient_local')


def _shape(node: Any) -> Any:
    """The key tree of a YAML document (values replaced by their kind)."""
    if isinstance(node, dict):
        return {k: _shape(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_shape(node[0])] if node else []
    return 'number' if isinstance(node, (int, float)) and not isinstance(node, bool) \
        else type(node).__name__


def test_metadata_has_the_shape_rosbags_writes_for_version_9(tmp_path: Path) -> None:
    """Cross-check with an independent rosbag2 v9 writer: the same keys, nesting and kinds."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, \
        QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    ours = tmp_path / 'ours'
    with BagWriter(ours, context=BagContext('shape')) as w:
        w.add_topic('/sim/truth', JS, full_schema(JS), [qos_profile()], type_hash(JS))
        w.write('/sim/truth', bytes(TS.serialize_cdr(_make(JS, 0, np.random.default_rng(1)),
                                                     JS)), T0)
    theirs = tmp_path / 'theirs'
    inf = QosTime(9223372036, 854775807)
    qos = Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE, inf,
              inf, QosLiveliness.AUTOMATIC, inf, False)
    with Writer(theirs, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.set_custom_data('his_control.description', 'shape')
        conn = writer.add_connection('/sim/truth', JS, typestore=TS, offered_qos_profiles=[qos])
        writer.write(conn, T0, bytes(TS.serialize_cdr(
            _make(JS, 0, np.random.default_rng(1)), JS)))
    a = yaml.safe_load((ours / 'metadata.yaml').read_text())
    b = yaml.safe_load((theirs / 'metadata.yaml').read_text())
    a['rosbag2_bagfile_information']['custom_data'] = {'his_control.description': 'shape'}
    assert _shape(a) == _shape(b)
    ta = a['rosbag2_bagfile_information']['topics_with_message_count'][0]['topic_metadata']
    tb = b['rosbag2_bagfile_information']['topics_with_message_count'][0]['topic_metadata']
    assert ta == tb, 'the same topic, type, QoS (v9 names) and type hash'


def test_parameters_at_a_time_apply_the_recorded_parameter_events(tmp_path: Path) -> None:
    from his_control.recording.bag_reader import parameters_at
    PE = 'rcl_interfaces/msg/ParameterEvent'
    P = TS.types['rcl_interfaces/msg/Parameter']
    PV = TS.types['rcl_interfaces/msg/ParameterValue']
    Time = TS.types['builtin_interfaces/msg/Time']

    def value(v: object) -> Any:
        kw: dict[str, Any] = dict(
            type=4 if isinstance(v, str) else 3, bool_value=False, integer_value=0,
            double_value=v if isinstance(v, float) else 0.0,
            string_value=v if isinstance(v, str) else '',
            byte_array_value=np.array([], dtype=np.uint8), bool_array_value=np.array(
                [], dtype=np.bool_), integer_array_value=np.array([], dtype=np.int64),
            double_array_value=np.array([], dtype=np.float64), string_array_value=[])
        return PV(**kw)

    def event(node: str, changed: dict[str, object], deleted: tuple[str, ...] = ()) -> bytes:
        return bytes(TS.serialize_cdr(TS.types[PE](
            stamp=Time(sec=0, nanosec=0), node=node, new_parameters=[],
            changed_parameters=[P(name=k, value=value(v)) for k, v in changed.items()],
            deleted_parameters=[P(name=k, value=value('')) for k in deleted]), PE))

    ctx = BagContext('', {'/lqr_controller': {'mode': 'passive', 'design.preset': 'moderate',
                                              'gain': 1.0}})
    w = BagWriter(tmp_path / 'bag', WriterOptions(), ctx, T0)
    w.add_topic('/parameter_events', PE, full_schema(PE), [qos_profile('reliable')],
                type_hash(PE))
    w.write('/parameter_events', event('/lqr_controller', {'mode': 'active'}), T0 + 10, T0)
    w.write('/parameter_events', event('/sim_rig', {'mode': 'x'}), T0 + 15, T0)
    w.write('/parameter_events', event('/lqr_controller', {'design.preset': 'aggressive'},
                                       ('gain',)), T0 + 20, T0)
    w.close()
    bag = read_bag(tmp_path / 'bag')
    assert parameters_at(bag, 'lqr_controller', T0) == {
        'mode': 'passive', 'design.preset': 'moderate', 'gain': 1.0}
    assert parameters_at(bag, '/lqr_controller', T0 + 10)['mode'] == 'active'
    assert parameters_at(bag, '/lqr_controller') == {'mode': 'active',
                                                     'design.preset': 'aggressive'}
    assert parameters_at(bag, '/nobody') == {}
