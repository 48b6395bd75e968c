"""lqr_controller with real rclpy: lifecycle gating and reset, modes, watchdog, run-time
redesign (also through the parameter service), use_sim_time fixed at start."""
from __future__ import annotations

import time
from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

import numpy as np  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from his_control.ros.lqr_controller import LqrControllerNode  # noqa: E402
from his_control.ros.msgs import STATE_QOS, joint_state  # noqa: E402


class Harness:
    """Publishes estimates and actuator states; records the commands."""

    def __init__(self, ctx: Any, executor: Any, **params: Any) -> None:
        self.ctrl = LqrControllerNode(context=ctx, parameter_overrides=[
            Parameter(k.replace('__', '.'), value=v) for k, v in params.items()])
        self.node = rclpy.create_node('harness', context=ctx)
        executor.add_node(self.ctrl)
        executor.add_node(self.node)
        self.executor = executor
        self.cmds: list[tuple[int, float]] = []
        # A deep queue: a stalled executor must not lose the commands the tests count.
        self.node.create_subscription(JointState, 'actuator/speed_cmd', self._on_cmd,
                                      QoSProfile(depth=1000,
                                                 reliability=ReliabilityPolicy.RELIABLE))
        self.est = self.node.create_publisher(JointState, 'roll/estimate', STATE_QOS)
        self.act = self.node.create_publisher(JointState, 'actuator/state', STATE_QOS)

    def _on_cmd(self, msg: JointState) -> None:
        self.cmds.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                          msg.velocity[0]))

    def feed(self, seconds: float, roll: float = 0.03, valid: bool = True) -> None:
        """Publish estimate + actuator state at ~200 Hz for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = self.ctrl.get_clock().now().nanoseconds
            self.act.publish(joint_state(now, ['his_motor', 'his_piston'], [0.0, 0.0],
                                         [0.0, 0.0], [0.0, 0.0]))
            self.est.publish(joint_state(
                now, ['roll', 'estimate_valid', 'x1', 'x2', 'd'],
                [roll, 1.0 if valid else 0.0, roll, 0.0, 0.0], [0.0] * 5, [0.0] * 5))
            tick = time.monotonic() + 0.005
            while time.monotonic() < tick:
                self.executor.spin_once(timeout_sec=0.001)

    def drain(self, seconds: float = 0.1) -> None:
        """Spin without publishing, so messages in flight arrive."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def now(self) -> int:
        return self.ctrl.get_clock().now().nanoseconds

    def heard(self) -> None:
        """Wait until the harness has matched the configured controller's command publisher:
        a silence checked before that proves nothing."""
        assert spin_until(self.executor,
                          lambda: self.ctrl.pub_cmd.get_subscription_count() >= 1, 10.0)


def test_nothing_is_published_before_activation(ros_context: Any, executor: Any) -> None:
    h = Harness(ros_context, executor, mode='active')
    h.feed(0.5)
    assert h.cmds == [] and h.ctrl.controller is None and h.ctrl.pub_cmd is None
    h.ctrl.trigger_configure()
    h.heard()
    h.feed(0.5)
    assert h.cmds == []                           # configured but inactive: silent
    h.ctrl.trigger_activate()
    h.feed(0.5)
    assert len(h.cmds) > 20 and any(abs(u) > 1.0 for _, u in h.cmds)
    # Nothing runs between these two lines (the test is the executor's only thread): a
    # command stamped at or after t_deact comes from the deactivation or after it.
    t_deact = h.now()
    h.ctrl.trigger_deactivate()
    assert spin_until(executor, lambda: any(t >= t_deact for t, _ in h.cmds), 5.0)
    assert next(u for t, u in h.cmds if t >= t_deact) == 0.0    # a final stop
    h.feed(0.3)
    h.drain()
    assert [u for t, u in h.cmds if t >= t_deact] == [0.0]      # then silent


def test_passive_mode_then_service_switch(ros_context: Any, executor: Any) -> None:
    h = Harness(ros_context, executor, autostart=True)
    h.feed(0.4)
    assert h.cmds and all(u == 0.0 for _, u in h.cmds)     # passive: actuator held
    client = h.node.create_client(SetBool, '/lqr_controller/set_active')
    assert spin_until(executor, client.service_is_ready, 5.0)
    future = client.call_async(SetBool.Request(data=True))
    assert spin_until(executor, future.done, 5.0) and future.result().success
    h.cmds.clear()
    h.feed(0.4)
    assert any(abs(u) > 1.0 for _, u in h.cmds)
    assert h.ctrl.binding.value.mode == 'active'


def test_watchdog_and_invalid_estimate_stop_the_motor(ros_context: Any,
                                                      executor: Any) -> None:
    h = Harness(ros_context, executor, autostart=True, mode='active')
    max_age = int(h.ctrl.binding.value.estimate_max_age_s * 1e9)
    h.feed(0.3)
    assert any(abs(u) > 1.0 for _, u in h.cmds[-20:])
    # A valid estimate sent before t_invalid can only give a command stamped within
    # estimate_max_age_s of it (an older one is dropped on arrival): every command stamped
    # later comes from an invalid estimate or the watchdog.
    t_invalid = h.now()
    h.feed(0.35, valid=False)
    h.drain()
    after = [u for t, u in h.cmds if t >= t_invalid + max_age]
    assert len(after) >= 5 and all(u == 0.0 for u in after), after[:10]
    t_valid = h.now()
    h.feed(0.2)
    h.drain(0.01)
    assert any(abs(u) > 1.0 for t, u in h.cmds if t >= t_valid)    # driving again
    t_stop = h.now()
    assert spin_until(executor, lambda: any(u == 0.0 and t >= t_stop for t, u in h.cmds), 5.0)
    first_zero = next(t for t, u in h.cmds if u == 0.0 and t >= t_stop)
    # estimate_timeout 0.05 s + the watchdog period 0.02 s, with room for a loaded machine.
    assert first_zero - t_stop < 0.5e9


def test_preset_change_redesigns_and_bad_values_are_refused(ros_context: Any,
                                                            executor: Any) -> None:
    h = Harness(ros_context, executor, autostart=True, mode='active')
    k_before = h.ctrl.controller.design.K.copy()
    res = h.ctrl.set_parameters([Parameter('design.preset', value='aggressive')])[0]
    assert res.successful
    assert abs(h.ctrl.controller.design.K[-1]) == pytest.approx(3162.2777, rel=1e-6)
    assert abs(k_before[-1]) == pytest.approx(316.2278, rel=1e-6)
    res = h.ctrl.set_parameters([Parameter('design.preset', value='reckless')])[0]
    assert not res.successful and 'one of' in res.reason
    res = h.ctrl.set_parameters([Parameter('model_file', value='/nonexistent.yaml')])[0]
    assert not res.successful and 'cannot read model file' in res.reason
    res = h.ctrl.set_parameters_atomically([Parameter('design.preset', value='custom'),
                                            Parameter('design.q_diag', value=[1.0, 2.0])])
    assert not res.successful and '4 states' in res.reason
    assert h.ctrl.binding.value.design.preset == 'aggressive'
    res = h.ctrl.set_parameters_atomically([
        Parameter('design.preset', value='custom'),
        Parameter('design.q_diag', value=[1.0, 1.0, 1e3, 1e6])])
    assert res.successful
    assert abs(h.ctrl.controller.design.K[-1]) == pytest.approx(1000.0, rel=1e-6)


def test_command_stamps_stay_monotonic_across_a_watchdog_stop(ros_context: Any,
                                                              executor: Any) -> None:
    """The rig refuses a command older than the one in force: after a watchdog stop the
    regular commands must not carry older stamps, or the rig would ignore them."""
    h = Harness(ros_context, executor, autostart=True, mode='active')
    h.feed(0.2)
    h.drain(0.2)                               # the watchdog stops the motor
    assert h.cmds[-1][1] == 0.0
    n_stop = len(h.cmds)
    h.feed(0.2)
    h.drain(0.02)
    stamps = [t for t, _ in h.cmds]
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))
    assert any(abs(u) > 1.0 for _, u in h.cmds[n_stop:])   # the loop drives the motor again


def test_activation_resets_the_integral_and_the_last_inputs(ros_context: Any,
                                                            executor: Any) -> None:
    """While configured but inactive the estimates still reach the controller (a roll of
    0.03 rad for 0.6 s winds the integral up); activating must start from nothing, or the
    first commands carry the wound-up integral."""
    h = Harness(ros_context, executor, mode='active', integral_limit_rad_s=0.5)
    assert h.ctrl.trigger_configure() == TransitionCallbackReturn.SUCCESS
    h.heard()
    h.feed(0.6, roll=0.03)
    assert h.cmds == []
    c = h.ctrl.controller
    assert h.ctrl.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert c.integral == 0.0
    # The last inputs are forgotten too: no estimate since activation is a stale one, and
    # no piston position yet means no drive.
    now = h.ctrl.get_clock().now().nanoseconds
    assert c.watchdog(now) is not None and c.watchdog(now).status == 'stale'
    assert c.on_estimate(now, True, np.array([0.03, 0.0])).status == 'no_actuator'
    # Once running again the integral only holds what came after the activation.
    t0 = time.monotonic()
    h.feed(0.2, roll=0.03)
    elapsed = time.monotonic() - t0
    assert 0.0 < c.integral <= 0.03 * (elapsed + 0.05)


def _param_client(h: Harness) -> Any:
    client = AsyncParameterClient(h.node, '/lqr_controller')
    assert spin_until(h.executor, client.services_are_ready, 10.0)
    return client


def _set_remote(h: Harness, client: Any, params: list[Parameter]) -> list[Any]:
    future = client.set_parameters(params)
    assert spin_until(h.executor, future.done, 10.0)
    return list(future.result().results)


def test_q_diag_set_at_run_time_through_the_parameter_service(ros_context: Any,
                                                              executor: Any) -> None:
    """What ``ros2 param set`` does: the value arrives as a message (a double array is an
    array.array on the node), and was refused as 'expected a list of numbers'; integer lists
    and the empty list of a dump (sent as a bool array) are taken as doubles."""
    h = Harness(ros_context, executor, autostart=True, mode='active')
    client = _param_client(h)
    q = [1.0, 1.0, 1e3, 1e6]
    results = _set_remote(h, client, [
        Parameter('design.q_diag', Parameter.Type.DOUBLE_ARRAY, q),
        Parameter('design.preset', value='custom')])
    assert [r.successful for r in results] == [True, True], [r.reason for r in results]
    assert h.ctrl.binding.value.design.q_diag == q
    assert abs(h.ctrl.controller.design.K[-1]) == pytest.approx(1000.0, rel=1e-6)
    # An integer list (``ros2 param set ... "[1, 1, 100, 10000]"``) is a double list.
    results = _set_remote(h, client, [
        Parameter('design.q_diag', Parameter.Type.INTEGER_ARRAY, [1, 1, 100, 10000])])
    assert results[0].successful, results[0].reason
    assert h.ctrl.binding.value.design.q_diag == [1.0, 1.0, 100.0, 10000.0]
    assert h.ctrl.get_parameter('design.q_diag').type_ == Parameter.Type.DOUBLE_ARRAY
    assert abs(h.ctrl.controller.design.K[-1]) == pytest.approx(100.0, rel=1e-6)
    # Back to a preset, then the dump's empty list (a bool array on the wire).
    results = _set_remote(h, client, [Parameter('design.preset', value='moderate'),
                                      Parameter('design.q_diag', Parameter.Type.BOOL_ARRAY,
                                                [])])
    assert [r.successful for r in results] == [True, True], [r.reason for r in results]
    assert h.ctrl.binding.value.design.q_diag == []
    assert h.ctrl.get_parameter('design.q_diag').type_ == Parameter.Type.DOUBLE_ARRAY
    # Wrong values are still refused with the reason.
    results = _set_remote(h, client, [
        Parameter('design.q_diag', Parameter.Type.STRING_ARRAY, ['a'])])
    assert not results[0].successful
    results = _set_remote(h, client, [
        Parameter('design.q_diag', Parameter.Type.DOUBLE_ARRAY, [1.0, float('nan')])])
    assert not results[0].successful and 'finite' in results[0].reason


def test_use_sim_time_is_refused_at_run_time_and_diagnostics_go_on(ros_context: Any,
                                                                   executor: Any) -> None:
    """Switched on at run time with no /clock, every command was stamped 0 (the rig refused
    them) and /diagnostics went silent: it is read-only now."""
    h = Harness(ros_context, executor, autostart=True, mode='active')
    diags: list[Any] = []
    h.node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.extend(
        s for s in m.status if s.name == 'lqr_controller: controller'), 10)
    client = _param_client(h)
    result = _set_remote(h, client, [Parameter('use_sim_time', value=True)])[0]
    assert not result.successful and 'read-only' in result.reason
    assert h.ctrl.describe_parameter('use_sim_time').read_only
    assert h.ctrl.get_parameter('use_sim_time').value is False
    assert not h.ctrl.get_clock().ros_time_is_active
    h.cmds.clear()
    h.feed(0.3)
    assert h.cmds and all(t > 10**18 for t, _ in h.cmds)       # wall-clock stamps
    assert spin_until(executor, lambda: len(diags) >= 2, 10.0)


def test_diagnostics_come_in_sim_time_before_any_clock(ros_context: Any,
                                                       executor: Any) -> None:
    """Started with use_sim_time and no /clock yet, the node clock stands at 0 and its
    timers never fire; /diagnostics runs on the steady clock and still says how it is."""
    h = Harness(ros_context, executor, use_sim_time=True)
    diags: list[Any] = []
    h.node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.extend(
        s for s in m.status if s.name == 'lqr_controller: controller'), 10)
    assert h.ctrl.get_clock().now().nanoseconds == 0
    assert spin_until(executor, lambda: len(diags) >= 2, 10.0)
    assert diags[-1].message == 'not configured'
