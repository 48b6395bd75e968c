"""Issue 13: every subscription of every node ignores and counts any malformed message, and no
node dies; fed generated malformed messages (seeded, property-style) while the loop runs, the
rig stays within its limits and the loop goes on.

One JointState on ``actuator/speed_cmd`` whose names lacked ``his_motor`` raised ValueError in
``sim_rig`` (only KeyError/IndexError were caught) and killed it. Here the loop's nodes and a
configured ``fvi_sweep`` share the test's executor: an exception in any callback comes out of
``spin_once`` and fails the test (the rig's own callbacks spin on an executor of their own,
which keeps what they raise; its inputs are read by its physics thread, and each malformed
message must be counted).

The loop runs in lock step on sim time and every malformed message is fed between two of the
rig's samples and taken before the next: every node counts every one, on any machine.
"""
from __future__ import annotations

import math
import string
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from conftest import BackgroundExecutor, spin_until

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.errors import MessageError  # noqa: E402
from his_control.ros.fvi_sweep import FviSweepNode  # noqa: E402
from his_control.ros.lqr_controller import LqrControllerNode  # noqa: E402
from his_control.ros.lvdt_driver import LvdtDriverNode  # noqa: E402
from his_control.ros.msgs import (SENSOR_QOS, STATE_QOS, joint_values, ns_to_stamp,  # noqa: E402
                                  point_z, torque_x, vector_x)
from his_control.ros.roll_estimator import RollEstimatorNode  # noqa: E402
from his_control.ros.sim_rig import SimRigNode  # noqa: E402

SEED = 13
PER_TOPIC = 60
JOINT_FIELDS = ('position', 'velocity', 'effort')
NONFINITE = (math.nan, math.inf, -math.inf)


@dataclass(frozen=True)
class JointSpec:
    """A JointState subscription: the joints and the field read, the frame expected."""

    joints: tuple[str, ...]
    field: str
    frame: str | None = None


def _name(rng: np.random.Generator) -> str:
    return ''.join(rng.choice(list(string.ascii_lowercase + '_'), int(rng.integers(1, 12))))


def bad_joint_state(rng: np.random.Generator, spec: JointSpec, stamp_ns: int) -> JointState:
    """A JointState that is malformed for ``spec`` in one randomly chosen way."""
    names = list(spec.joints) + [_name(rng) for _ in range(int(rng.integers(0, 4)))]
    rng.shuffle(names)
    arrays = {f: list(rng.uniform(-1.0, 1.0, len(names))) for f in JOINT_FIELDS}
    frame = spec.frame or ''
    defects = ['missing', 'no_names', 'duplicate', 'length', 'empty', 'nonfinite']
    if spec.frame is not None:
        defects.append('frame')
    defect = str(rng.choice(defects))
    if defect == 'missing':
        gone = str(rng.choice(spec.joints))
        names = [n if n != gone else gone + '_' + _name(rng) for n in names]
    elif defect == 'no_names':
        names = []
    elif defect == 'duplicate':
        names.append(str(rng.choice(names)))
        for f in JOINT_FIELDS:
            arrays[f].append(0.0)
    elif defect == 'length':
        f = str(rng.choice(JOINT_FIELDS))
        n = len(names)
        wrong = [k for k in range(0, n + 4) if k != n and (k != 0 or f == spec.field)]
        arrays[f] = list(rng.uniform(-1.0, 1.0, int(rng.choice(wrong))))
    elif defect == 'empty':
        arrays[spec.field] = []
    elif defect == 'nonfinite':
        f = str(rng.choice(JOINT_FIELDS))
        arrays[f][int(rng.integers(len(names)))] = float(rng.choice(NONFINITE))
    else:
        frame = 'not_' + (spec.frame or '') + _name(rng)
    msg = JointState(name=names, position=arrays['position'], velocity=arrays['velocity'],
                     effort=arrays['effort'])
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    return msg


def bad_stamped(rng: np.random.Generator, cls: Any, frame: str | None, stamp_ns: int,
                part: Callable[[Any], list[Any]], allowed: tuple[str, ...]) -> Any:
    """A Vector3/Point/WrenchStamped with a non-finite component of ``allowed`` or, when a
    frame is expected, another frame."""
    msg = cls()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame or ''
    vectors = part(msg)
    for v in vectors:
        v.x, v.y, v.z = (float(x) for x in rng.uniform(-1e-3, 1e-3, 3))
    if frame is not None and rng.random() < 0.3:
        msg.header.frame_id = frame + '_' + _name(rng)
    else:
        which = str(rng.choice(allowed))
        setattr(vectors[int(which[0])], which[1], float(rng.choice(NONFINITE)))
    return msg


def test_generated_messages_are_malformed() -> None:
    """The generator's messages are all refused by the checked conversion (no valid one
    slips in and moves the rig)."""
    rng = np.random.default_rng(SEED)
    specs = [JointSpec(('his_motor',), 'velocity'), JointSpec(('his_piston',), 'position'),
             JointSpec(('estimate_valid', 'x1', 'x2'), 'position', 'base_link')]
    for _ in range(500):
        spec = specs[int(rng.integers(len(specs)))]
        with pytest.raises(MessageError):
            joint_values(bad_joint_state(rng, spec, 1), spec.joints, spec.field, spec.frame)
        with pytest.raises(MessageError):
            torque_x(bad_stamped(rng, WrenchStamped, 'roll_actuator', 1,
                                 lambda m: [m.wrench.force, m.wrench.torque],
                                 ('0x', '0y', '0z', '1x', '1y', '1z')), 'roll_actuator')
        with pytest.raises(MessageError):
            point_z(bad_stamped(rng, PointStamped, 'lvdt_left', 1, lambda m: [m.point],
                                ('0x', '0y', '0z')), 'lvdt_left')
        with pytest.raises(MessageError):
            vector_x(bad_stamped(rng, Vector3Stamped, None, 1, lambda m: [m.vector],
                                 ('0x', '0y', '0z')))


@pytest.fixture
def background(ros_context: Any) -> Iterator[BackgroundExecutor]:
    bg = BackgroundExecutor(ros_context)
    try:
        yield bg
    finally:
        bg.close()


def test_every_subscription_survives_malformed_messages(ros_context: Any, executor: Any,
                                                        background: BackgroundExecutor,
                                                        tmp_path: Path) -> None:
    # The loop in lock step on sim time (as his_experiment runs it): the rig steps on only
    # once the command of its newest sample is in, so the loop advances exactly as fast as
    # the test's executor serves it, on any machine (in real time, on a loaded one, the
    # controller dropped every estimate as stale and the loop stood still). The lock-step
    # timeout only paces a sample whose command was lost. The rig's own callbacks (its
    # status, services) spin apart: the feed below holds its physics still, and one of
    # them waits for that meanwhile (its inputs are read by the physics thread anyway).
    sim_time = [Parameter('use_sim_time', value=True)]
    rig = SimRigNode(context=ros_context, parameter_overrides=[
        Parameter('publish_clock', value=True), Parameter('lockstep', value=True),
        Parameter('real_time_factor', value=1.0), Parameter('lockstep_timeout_s', value=2.0)])
    # Publishing from the second sane reading (not the sixth): until the drivers publish,
    # most samples get no command and cost the rig its lock-step timeout each.
    drivers = [LvdtDriverNode(context=ros_context, parameter_overrides=[
        *sim_time, Parameter('side', value=side), Parameter('recovery_samples', value=1)])
        for side in ('left', 'right')]
    est = RollEstimatorNode(context=ros_context, parameter_overrides=sim_time)
    ctrl = LqrControllerNode(context=ros_context, parameter_overrides=[
        *sim_time, Parameter('autostart', value=True), Parameter('mode', value='active')])
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        *sim_time, Parameter('output_dir', value=str(tmp_path / 'fvi'))])
    background.executor.add_node(rig)
    for node in (*drivers, est, ctrl, fvi):
        executor.add_node(node)
    fvi.trigger_configure()              # its subscriptions exist once configured
    # On the rig's clock too: the generated messages are stamped as honest ones would be.
    probe = rclpy.create_node('probe', context=ros_context, parameter_overrides=sim_time)
    executor.add_node(probe)
    truth: list[JointState] = []      # not a topic fed here (actuator/state is)
    probe.create_subscription(JointState, 'sim/truth', truth.append,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    rng = np.random.default_rng(SEED)

    def joint(spec: JointSpec) -> Callable[[int], Any]:
        return lambda t: bad_joint_state(rng, spec, t)

    def stamped(cls: Any, frame: str | None, part: Callable[[Any], list[Any]],
                allowed: tuple[str, ...]) -> Callable[[int], Any]:
        return lambda t: bad_stamped(rng, cls, frame, t, part, allowed)
    vec = (lambda m: [m.vector])
    # topic -> (type, QoS, generator); each reaches every subscription of that topic
    feeds = {
        'actuator/speed_cmd': (JointState, STATE_QOS, joint(JointSpec(('his_motor',),
                                                                      'velocity'))),
        'disturbance/roll_moment': (WrenchStamped, STATE_QOS, stamped(
            WrenchStamped, 'roll_actuator', lambda m: [m.wrench.force, m.wrench.torque],
            ('0x', '0y', '0z', '1x', '1y', '1z'))),
        'lvdt/left/raw': (Vector3Stamped, SENSOR_QOS, stamped(Vector3Stamped, 'lvdt_left', vec,
                                                              ('0y', '0z'))),
        'lvdt/right/raw': (Vector3Stamped, SENSOR_QOS, stamped(Vector3Stamped, 'lvdt_right',
                                                               vec, ('0y', '0z'))),
        'lvdt/left/displacement': (PointStamped, SENSOR_QOS, stamped(
            PointStamped, 'lvdt_left', lambda m: [m.point], ('0x', '0y', '0z'))),
        'lvdt/right/displacement': (PointStamped, SENSOR_QOS, stamped(
            PointStamped, 'lvdt_right', lambda m: [m.point], ('0x', '0y', '0z'))),
        'actuator/state': (JointState, STATE_QOS, joint(JointSpec(('his_piston',),
                                                                  'position'))),
        'roll/estimate': (JointState, STATE_QOS, joint(JointSpec(
            ('estimate_valid', 'x1', 'x2'), 'position', 'base_link'))),
        'roll/measured': (Vector3Stamped, STATE_QOS, stamped(Vector3Stamped, None, vec,
                                                             ('0x', '0y', '0z'))),
    }
    pubs = {topic: probe.create_publisher(cls, topic, qos)
            for topic, (cls, qos, _) in feeds.items()}
    # Discovery, then the loop runs (estimates valid, commands flowing): events, each with a
    # generous limit (on a fast machine they come in a second or two).
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0
                                            for p in pubs.values()), 60.0)
    assert spin_until(executor, lambda: ctrl.controller is not None and
                      ctrl.controller.count['active'] > 20, 60.0)

    def counts() -> dict[str, int]:
        return {'sim_rig': rig._refusals.malformed,
                'lvdt_left': drivers[0]._refusals.malformed,
                'lvdt_right': drivers[1]._refusals.malformed,
                'roll_estimator': est._refusals.malformed,
                'lqr_controller': ctrl._refusals.malformed,
                'fvi_sweep': fvi._refusals.malformed}
    # Every node hears and counts every one: rig 2 topics, estimator 4, controller 2, each
    # driver and the sweep 1.
    expected = {'sim_rig': 2, 'lvdt_left': 1, 'lvdt_right': 1, 'roll_estimator': 4,
                'lqr_controller': 2, 'fvi_sweep': 1}

    def settled() -> bool:
        # The estimate of the rig's newest sample has reached the controller: nothing of the
        # loop is in flight (the rig, held, steps no further).
        return est._last_stamp_ns == rig.rig.t_ns and \
            ctrl.controller._last_seen_ns == rig.rig.t_ns

    def taken(n: int, names: tuple[str, ...]) -> bool:
        now = counts()
        return all(now[name] >= expected[name] * n for name in names)
    others = tuple(name for name in expected if name != 'sim_rig')
    for n in range(1, PER_TOPIC + 1):
        # The controller keeps only the newest estimate (depth 1): a malformed one and an
        # honest one in its queue together would push one out (a count short, or a sample
        # without its command that the rig waits out). So each round is fed with the rig
        # held (its physics waits for its lock) and the loop settled on the rig's newest
        # sample, and taken in full before the rig goes on: nothing is lost from a queue,
        # however slow the machine.
        with rig._lock:
            assert spin_until(executor, settled, 60.0), f'round {n}: the loop never settled'
            for topic, (_, _, make) in feeds.items():
                now = probe.get_clock().now().nanoseconds
                pubs[topic].publish(make(now - int(rng.integers(0, 5_000_000))))
            assert spin_until(executor, lambda n=n: taken(n, others), 60.0), \
                f'round {n}: counted {counts()}, expected {n} per topic'
        # The rig reads its two topics on its physics thread, once it may step again.
        assert spin_until(executor, lambda n=n: taken(n, ('sim_rig',)), 60.0), \
            f'round {n}: counted {counts()}, expected {n} per topic'
    active = ctrl.controller.count['active']
    # The loop goes on: more active commands (each needs a fresh, valid estimate), for as
    # long again as the feed took in rig time.
    assert spin_until(executor, lambda: ctrl.controller.count['active'] > active + 100, 60.0)
    final = counts()
    print(f'malformed messages counted: {final}')
    for name, topics in expected.items():
        assert final[name] == topics * PER_TOPIC, name
    # The rig stayed within its limits, every value finite, and the loop went on.
    p = rig.binding.value.actuator
    assert len(truth) > 100
    for m in truth:                   # his_piston (m, m/s), his_motor (rad, rad/s, command)
        assert all(map(math.isfinite, [*m.position, *m.velocity, *m.effort]))
        assert abs(m.position[1]) <= p.travel_limit_m
        assert abs(m.velocity[2]) <= p.max_speed_rad_s
        assert abs(m.effort[2]) <= p.max_speed_rad_s
        assert m.effort[3] == 0.0     # no disturbance was ever applied
    assert ctrl.controller.count['active'] > active
    assert rig._physics.is_alive()
    assert background.errors == []
