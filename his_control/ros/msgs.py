"""Message conversion shared by the nodes (stamps, joint states, diagnostics, QoS).

Every subscription callback reads its message through the checked helpers here
(:func:`joint_values`, :func:`vector_x`, :func:`point_z`, :func:`torque_x`): a malformed
message (joint names missing or duplicated, arrays whose lengths do not match the names, an
empty array where a value is read, a non-finite number anywhere, a frame other than the one
expected) raises the one project error :class:`MessageError`, which the callback counts and
logs (throttled) and otherwise ignores. An empty ``frame_id`` is accepted (a bridge that sets
none); any other frame than the expected one is not.
"""
from __future__ import annotations

import importlib
import math
import time
from array import array
from typing import Any, Iterable, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import JointState

from his_control.core.errors import MessageError, SchemaError
from his_control.core.units import NS, stamp_ns


#: LVDT samples: newest matters, a lost one is replaced by the next (sensor-data QoS).
SENSOR_QOS = qos_profile_sensor_data
#: Commands, states, estimates: reliable, a short queue.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: Publishers of the loop's streams (states, estimates, commands): reliable, and half a
#: second of history at 200 Hz, so a reliable reader that stalls (a recorder) misses nothing;
#: the control subscribers keep STATE_QOS's short queue (the newest value matters).
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: A control input where only the newest matters (the controller's estimate): reliable, one
#: deep, so a subscriber that fell behind takes the newest and never works through a backlog.
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: /clock: reliable publisher, so best-effort and reliable subscribers both match it.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE)


def ns_to_stamp(t_ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(t_ns // NS), nanosec=int(t_ns % NS))


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp_ns(stamp)


def joint_state(t_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float], effort: Sequence[float]) -> JointState:
    """A stamped JointState with the given joints."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.name = list(names)
    # array('d') is the field's own storage: no per-element conversion on assignment.
    msg.position = array('d', position)
    msg.velocity = array('d', velocity)
    msg.effort = array('d', effort)
    return msg


def check_finite(values: Iterable[float], what: str) -> None:
    """MessageError unless every one of ``values`` is finite."""
    if not all(map(math.isfinite, values)):
        raise MessageError(f'non-finite value in {what}')


def check_frame(header: Any, frame: str | None) -> None:
    """MessageError when ``header.frame_id`` is set and is not ``frame`` (None: any)."""
    if frame is not None and header.frame_id and header.frame_id != frame:
        raise MessageError(f'frame {header.frame_id!r}, expected {frame!r}')


_JOINT_FIELDS = ('position', 'velocity', 'effort')


def joint_values(msg: JointState, joints: Sequence[str], field: str,
                 frame: str | None = None) -> list[float]:
    """The ``field`` ('position', 'velocity' or 'effort') of each of ``joints`` in ``msg``.

    MessageError for a malformed message: no names, a name twice, a wanted joint missing,
    the read array empty or not as long as the names, another array neither empty nor as
    long, a non-finite value in any array, a frame other than ``frame``.
    """
    names = msg.name
    n = len(names)
    if n == 0:
        raise MessageError('no joint names')
    index = {name: i for i, name in enumerate(names)}
    if len(index) != n:
        raise MessageError(f'joint names repeated: {list(names)[:8]}')
    for name in _JOINT_FIELDS:
        values = getattr(msg, name)
        if len(values) != n and (len(values) != 0 or name == field):
            raise MessageError(f'{len(values)} {name} value(s) for {n} joint name(s)')
        check_finite(values, name)
    check_frame(msg.header, frame)
    values = getattr(msg, field)
    try:
        return [float(values[index[j]]) for j in joints]
    except KeyError as exc:
        raise MessageError(f'no joint {exc.args[0]!r} in {list(names)[:8]}') from None


def joint_value(msg: JointState, joint: str, field: str, frame: str | None = None) -> float:
    """The ``field`` of ``joint`` in ``msg``; MessageError as :func:`joint_values`."""
    return joint_values(msg, (joint,), field, frame)[0]


def joint_velocity(msg: JointState, joint: str) -> float:
    """The velocity of ``joint`` in ``msg``; MessageError as :func:`joint_values`."""
    return joint_values(msg, (joint,), 'velocity')[0]


def vector_x(msg: Any, frame: str | None = None) -> float:
    """``vector.x`` of a Vector3Stamped; MessageError for a non-finite component or a frame
    other than ``frame``."""
    v = msg.vector
    check_finite((v.x, v.y, v.z), 'vector')
    check_frame(msg.header, frame)
    return float(v.x)


def point_z(msg: Any, frame: str | None = None) -> float:
    """``point.z`` of a PointStamped; MessageError as :func:`vector_x`."""
    pt = msg.point
    check_finite((pt.x, pt.y, pt.z), 'point')
    check_frame(msg.header, frame)
    return float(pt.z)


def torque_x(msg: Any, frame: str | None = None) -> float:
    """``wrench.torque.x`` of a WrenchStamped; MessageError as :func:`vector_x` (any of the
    six components)."""
    f, t = msg.wrench.force, msg.wrench.torque
    check_finite((f.x, f.y, f.z, t.x, t.y, t.z), 'wrench')
    check_frame(msg.header, frame)
    return float(t.x)


class RefusalLog:
    """What a node's callbacks refused: counts (``malformed`` messages, ``refused`` samples
    the gates or the core turned down), the last reason, a throttled warning.

    Cheap per message (a counter and a clock read; the text is formatted once per log
    period), so a flood of bad messages costs the node little more than receiving them.
    """

    def __init__(self, logger: Any, period_s: float = 1.0) -> None:
        self._logger = logger
        self._period_s = period_s
        self._next_log = 0.0
        self.malformed = 0
        self.refused = 0
        self._last: tuple[str, Exception] | None = None

    def note(self, what: str, exc: Exception) -> None:
        """Count ``exc`` (a MessageError is malformed, anything else refused) for ``what``."""
        if isinstance(exc, MessageError):
            self.malformed += 1
        else:
            self.refused += 1
        self._last = (what, exc)
        now = time.monotonic()
        if now >= self._next_log:
            self._next_log = now + self._period_s
            self._logger.warning(f'{what} ignored: {exc}')

    def take_last(self) -> str:
        """The last refusal as text ('' if none since the previous call), then forget it."""
        last, self._last = self._last, None
        return '' if last is None else f'{last[0]} ignored: {last[1]}'


def diag_status(name: str, hardware_id: str, level: bytes, message: str,
                values: dict[str, object]) -> DiagnosticStatus:
    """A DiagnosticStatus with key/value pairs rendered as text."""
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def rate_status(name: str, hardware_id: str, rate: Any) -> DiagnosticStatus:
    """The DiagnosticStatus of a :class:`his_control.core.rate.RateStatus`."""
    return diag_status(name, hardware_id, bytes([rate.level]), rate.message, rate.values)


def message_class(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Type`` (imports ``pkg.msg``); SchemaError if none."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3:
        raise SchemaError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise SchemaError(f'no Python message class for {type_name}: {exc}') from None
