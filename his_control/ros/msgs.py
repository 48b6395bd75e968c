"""Message conversion shared by the nodes (stamps, joint states, diagnostics, QoS)."""
from __future__ import annotations

import importlib
from array import array
from typing import Any, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import JointState

from his_control.recording.schemas import SchemaError

NS = 1_000_000_000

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
#: /clock: reliable publisher, so best-effort and reliable subscribers both match it.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE)


def ns_to_stamp(t_ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(t_ns // NS), nanosec=int(t_ns % NS))


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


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


def joint_velocity(msg: JointState, joint: str) -> float:
    """The velocity of ``joint`` in ``msg`` (the only entry if names are empty); KeyError."""
    if msg.name:
        index = list(msg.name).index(joint)
    elif len(msg.velocity) == 1:
        index = 0
    else:
        raise KeyError(joint)
    return float(msg.velocity[index])


def diag_status(name: str, hardware_id: str, level: bytes, message: str,
                values: dict[str, object]) -> DiagnosticStatus:
    """A DiagnosticStatus with key/value pairs rendered as text."""
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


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
