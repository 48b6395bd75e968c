"""fvi_sweep with real rclpy against sim_rig in-process (sim time, faster than real time)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.core.errors import ConfigError  # noqa: E402
from his_control.core.lti import TransferFunction  # noqa: E402
from his_control.core.model_io import load_model  # noqa: E402
from his_control.ros.fvi_sweep import FviSweepNode  # noqa: E402
from his_control.ros.msgs import STATE_QOS, ns_to_stamp, stamp_to_ns  # noqa: E402
from his_control.ros.sim_rig import SimRigNode  # noqa: E402

# A well-damped plant (1.5 Hz, damping 0.25: the transient is gone in 2 s) keeps the sweep
# short. SI: rad per N*m.
PLANT = TransferFunction.from_coefficients([-0.001, 0.178], [1.0, 4.71, 88.8])


class Probe:
    """Records the moment, the progress and the diagnostics; drives the lifecycle."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('fvi_probe', context=ctx)
        executor.add_node(self.node)
        self.executor = executor
        self.moment: list[tuple[int, float]] = []
        self.progress: list[DiagnosticStatus] = []
        self.diagnostics: list[DiagnosticStatus] = []
        sub = self.node.create_subscription
        sub(WrenchStamped, 'disturbance/roll_moment',
            lambda m: self.moment.append((stamp_to_ns(m.header.stamp), m.wrench.torque.x)),
            STATE_QOS)
        sub(DiagnosticStatus, 'fvi/progress', self.progress.append, STATE_QOS)
        sub(DiagnosticArray, '/diagnostics',
            lambda m: self.diagnostics.extend(s for s in m.status if s.name == 'fvi_sweep'),
            STATE_QOS)
        self.lifecycle = self.node.create_client(ChangeState, '/fvi_sweep/change_state')

    def transition(self, transition_id: int) -> bool:
        assert spin_until(self.executor, self.lifecycle.service_is_ready, 5.0)
        req = ChangeState.Request()
        req.transition.id = transition_id
        future = self.lifecycle.call_async(req)
        assert spin_until(self.executor, future.done, 10.0)
        return bool(future.result().success)

    def values(self, status: DiagnosticStatus) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values}


def start(ctx: Any, executor: Any, tmp_path: Path, rtf: float = 2.0,
          **overrides: Any) -> tuple[SimRigNode, FviSweepNode, Probe]:
    model = tmp_path / 'plant.yaml'
    model.write_text(f'num: {list(PLANT.num)}\nden: {list(PLANT.den)}\n'
                     'input_unit: N*m\noutput_unit: rad\n')
    # The rig's physics runs on its own thread, at its own pace, while the sweep and the
    # probe share the test's one executor: at x2 (not x5) that executor mostly keeps up with
    # the rig's 400 samples/s of sim/truth on a loaded machine (falling behind, it sees the
    # roll late on the rig's clock; roll_timeout_s of 5 s of rig time lets it catch up: a
    # lost measurement is the unit tests' and the fault suite's case, not these).
    rig = SimRigNode(context=ctx, parameter_overrides=[
        Parameter('model_file', value=str(model)), Parameter('publish_clock', value=True),
        Parameter('real_time_factor', value=rtf)])
    # Roll from the rig's ground truth: the test needs no estimator. The sweep excites once
    # the rig and the probe both listen: the probe hears every moment it sends.
    params = dict(roll_topic='sim/truth', roll_type='joint_state', count=3, f_min_hz=0.7,
                  f_max_hz=2.5, settle_min_s=2.0, measure_periods=3, measure_min_s=1.0,
                  ramp_max_s=0.5, output_dir=str(tmp_path / 'fvi'), min_subscribers=2,
                  roll_timeout_s=5.0)
    params.update(overrides)
    fvi = FviSweepNode(context=ctx, parameter_overrides=[
        Parameter('use_sim_time', value=True)] + [
        Parameter(k.replace('__', '.'), value=v) for k, v in params.items()])
    executor.add_node(rig)
    executor.add_node(fvi)
    return rig, fvi, Probe(ctx, executor)


def test_node_identifies_the_plant(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    # The input is the moment the rig applied (sim/truth effort): in sim time the commanded
    # moment reaches the rig 0-2 rig samples late, varying with the load (see the report).
    rig, fvi, probe = start(ros_context, executor, tmp_path, input_source='joint_state',
                            **{'fit.weighting': 'relative'})
    assert probe.transition(Transition.TRANSITION_CONFIGURE)
    # Configured but not active: the rig must not move (the probe listens: not vacuous).
    assert spin_until(executor, lambda: fvi._pub_moment.get_subscription_count() >= 2, 10.0)
    spin_until(executor, lambda: False, 0.5)
    assert probe.moment == [] and rig.rig.t_ns > 2 * 10**8
    assert probe.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(executor, lambda: fvi.results is not None, 60.0), fvi.session.state
    assert fvi.session.state == 'done'
    points = fvi.session.points
    assert len(points) == 3
    for p in points:
        exact = PLANT.freqresp(np.array([p.omega_rad_s]))[0]
        # sim_rig's applied moment is constant over each 5 ms publish period and reported at
        # its end (input_sampling hold_before): magnitude within 3 %, phase within 2 deg (the
        # rest is the 2 s settle of a transient near the resonance).
        assert abs(p.g) == pytest.approx(abs(exact), rel=0.03)
        assert math.degrees(abs(np.angle(p.g / exact))) < 2.0
        assert p.coherence > 0.99
    res = fvi.results
    assert res is not None and res.fit is not None and res.model is not None
    (pole,) = res.fit.poles()
    wn = math.sqrt(PLANT.den[2])
    assert pole.natural_frequency_hz * 2 * math.pi == pytest.approx(wn, rel=0.02)
    assert pole.damping == pytest.approx(PLANT.den[1] / (2 * wn), rel=0.1)
    # The fit's zero absorbs the timing error; the DC gain is extrapolated below 0.7 Hz.
    assert res.model.si().dc_gain() == pytest.approx(PLANT.dc_gain(), rel=0.05)
    assert load_model(res.files['model']).input_unit == 'N*m'
    assert res.files['bode'].stat().st_size > 10000
    # Progress: every step was announced, then done with the output folder.
    assert spin_until(executor, lambda: any(
        probe.values(s)['state'] == 'done' and probe.values(s)['output'] for s in
        probe.progress), 5.0)
    steps = {probe.values(s)['step'] for s in probe.progress}
    assert {'1', '2', '3'} <= steps
    assert all(s.level != DiagnosticStatus.ERROR for s in probe.progress)
    assert probe.diagnostics
    # The moment came on the node's (sim) clock, smoothly: ramps, no step at start or end.
    u = np.array([v for _, v in probe.moment])
    assert np.max(np.abs(u)) == pytest.approx(5.0, rel=0.01)
    assert abs(u[0]) < 0.05 and u[-1] == 0.0


def test_roll_limit_aborts_and_the_moment_ramps_to_zero(ros_context: Any, executor: Any,
                                                        tmp_path: Path) -> None:
    # 30 N*m at the resonance would roll about 6 deg; the limit is 1 deg.
    # The measured-moment input path (the rig's applied moment) is exercised here too.
    _, fvi, probe = start(ros_context, executor, tmp_path, count=1, f_min_hz=1.5,
                          f_max_hz=1.5, amplitude_nm=30.0, roll_limit_deg=1.0,
                          abort_ramp_s=0.3, ramp_max_s=2.0, input_source='joint_state')
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_until(executor, lambda: fvi.session.state == 'aborted', 30.0)
    assert 'beyond the limit 1 deg' in fvi.session.reason
    assert spin_until(executor, lambda: any(
        s.level == DiagnosticStatus.ERROR and 'limit' in probe.values(s)['reason']
        for s in probe.progress), 5.0)
    assert any(s.level == DiagnosticStatus.ERROR for s in probe.diagnostics)
    spin_until(executor, lambda: False, 0.5)
    abort_ns = fvi.session.abort_ns
    assert abort_ns is not None
    t = np.array([s for s, _ in probe.moment])
    u = np.array([v for _, v in probe.moment])
    tail = u[t >= abort_ns]
    assert np.max(np.abs(u[t < abort_ns])) > 5.0          # it was exciting
    # From the abort on, |u| falls linearly to zero over 0.3 s without a step, stays there.
    assert np.all(np.diff(np.abs(tail)) <= 1e-9)
    assert tail[-1] == 0.0
    # A linear ramp from at most 30 N*m over 0.3 s: each step at most 100 N*m/s times the
    # time since the one before (a late tick on a loaded machine makes a longer one).
    t_tail = t[t >= abort_ns] / 1e9
    assert np.all(np.abs(np.diff(tail)) <= 30.0 / 0.3 * np.diff(t_tail) * (1 + 1e-9) + 1e-9)
    first_zero = t[t >= abort_ns][int(np.argmax(tail == 0.0))]
    assert (first_zero - abort_ns) / 1e9 == pytest.approx(0.3, abs=0.03)
    assert (fvi.results is not None and 'report' in fvi.results.files
            and 'aborted' in fvi.results.files['report'].read_text())


def test_abort_service_and_parameters_fixed_while_running(ros_context: Any, executor: Any,
                                                          tmp_path: Path) -> None:
    _, fvi, probe = start(ros_context, executor, tmp_path, abort_ramp_s=0.2)
    abort = probe.node.create_client(Trigger, '/fvi_sweep/abort')
    assert spin_until(executor, abort.service_is_ready, 5.0)
    fvi.trigger_configure()
    fvi.trigger_activate()
    assert spin_until(executor, lambda: len(probe.moment) > 100, 20.0)
    res = fvi.set_parameters([Parameter('amplitude_nm', value=1.0)])[0]
    assert not res.successful and 'fixed while a sweep runs' in res.reason
    future = abort.call_async(Trigger.Request())
    assert spin_until(executor, future.done, 5.0) and future.result().success
    assert spin_until(executor, lambda: fvi.session.state == 'aborted', 10.0)
    assert 'operator request' in fvi.session.reason
    spin_until(executor, lambda: False, 0.3)
    assert probe.moment[-1][1] == 0.0
    assert fvi.set_parameters([Parameter('amplitude_nm', value=1.0)])[0].successful


def test_deactivate_stops_at_once_and_topic_parameters_wait_for_cleanup(
        ros_context: Any, executor: Any, tmp_path: Path) -> None:
    _, fvi, probe = start(ros_context, executor, tmp_path)
    assert fvi.trigger_configure() == fvi.trigger_activate()
    res = fvi.set_parameters([Parameter('roll_topic', value='roll/other')])[0]
    assert not res.successful and 'clean up first' in res.reason
    assert spin_until(executor, lambda: len(probe.moment) > 100, 20.0)
    assert abs(probe.moment[-1][1]) > 0.0
    fvi.trigger_deactivate()
    spin_until(executor, lambda: False, 0.2)     # what was in flight arrives
    assert probe.moment[-1][1] == 0.0           # one final zero
    n = len(probe.moment)
    spin_until(executor, lambda: False, 0.5)
    assert fvi.session.state == 'aborted' and fvi.session.reason == 'deactivated'
    assert len(probe.moment) == n               # then nothing
    assert fvi.results is not None and 'deactivated' in fvi.results.files['report'].read_text()
    assert fvi.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert fvi.set_parameters([Parameter('roll_topic', value='roll/other')])[0].successful


def test_no_listener_never_excites_and_gives_up(ros_context: Any, executor: Any,
                                                tmp_path: Path) -> None:
    # Three subscribers wanted, two listen (the rig and the probe): the roll comes, the sweep
    # never excites and gives up after start_timeout_s (sim time), saying why.
    _, fvi, probe = start(ros_context, executor, tmp_path, min_subscribers=3,
                          start_timeout_s=5.0)
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_until(executor, lambda: fvi.session.state == 'aborted', 30.0)
    assert fvi.session.reason == \
        '2 of min_subscribers=3 subscriber(s) of the moment within 5 s'
    assert fvi.session.plan_start_ns is None
    spin_until(executor, lambda: False, 0.3)
    assert probe.moment and all(u == 0.0 for _, u in probe.moment)
    assert spin_until(executor, lambda: any(
        s.level == DiagnosticStatus.ERROR and 'subscriber' in probe.values(s)['reason']
        for s in probe.progress), 5.0)


def test_listener_lost_mid_sweep_aborts_with_the_ramp(ros_context: Any, executor: Any,
                                                      tmp_path: Path) -> None:
    # Two subscribers wanted (the rig and the probe); the probe's goes away mid-sweep: the
    # sweep aborts, and the moment it commands ramps linearly to zero over abort_ramp_s.
    _, fvi, probe = start(ros_context, executor, tmp_path, min_subscribers=2,
                          abort_ramp_s=0.3)
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_until(executor, lambda: fvi.session.state == 'running' and
                      len(probe.moment) > 100 and abs(probe.moment[-1][1]) > 0.5, 30.0)
    sub = next(s for s in probe.node.subscriptions if s.topic_name == '/disturbance/roll_moment')
    probe.node.destroy_subscription(sub)
    assert spin_until(executor, lambda: fvi.session.state == 'aborted', 10.0)
    assert 'the rig stopped listening' in fvi.session.reason
    t, u = fvi.session.commands.arrays()
    abort_ns = fvi.session.abort_ns
    assert abort_ns is not None
    tail = u[t >= abort_ns]
    assert abs(tail[0]) > 0.1 and tail[-1] == 0.0
    assert np.all(np.diff(np.abs(tail)) <= 1e-9)
    first_zero = t[t >= abort_ns][int(np.argmax(tail == 0.0))]
    assert (first_zero - abort_ns) / 1e9 == pytest.approx(0.3, abs=0.03)


@pytest.mark.parametrize('where', ['/proc/his_fvi_results', 'file/sub'])
def test_unwritable_output_dir_is_refused_before_the_sweep(
        ros_context: Any, executor: Any, tmp_path: Path, where: str) -> None:
    (tmp_path / 'file').write_text('a file, not a folder')
    bad = where if where.startswith('/') else str(tmp_path / where)
    with pytest.raises(ConfigError, match=f"output_dir='{bad}' cannot be written"):
        FviSweepNode(context=ros_context, parameter_overrides=[
            Parameter('output_dir', value=bad)])
    _, fvi, _probe = start(ros_context, executor, tmp_path)
    res = fvi.set_parameters([Parameter('output_dir', value=bad)])[0]
    assert not res.successful and 'cannot be written' in res.reason
    assert fvi.binding.value.output_dir == str(tmp_path / 'fvi')


def test_noise_alone_identifies_nothing(ros_context: Any, executor: Any,
                                        tmp_path: Path) -> None:
    # No rig: a listener takes the moment and a roll that is noise alone comes back (what a
    # sweep sees with the rig switched off). The sweep runs, keeps its points and raw data,
    # writes no model and says so as an ERROR.
    from geometry_msgs.msg import Vector3Stamped
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in dict(
            count=3, f_min_hz=1.0, f_max_hz=3.0, settle_min_s=0.5, settle_periods=0.0,
            measure_periods=2, measure_min_s=0.0, ramp_max_s=0.2,
            output_dir=str(tmp_path / 'fvi')).items()])
    executor.add_node(fvi)
    probe = Probe(ros_context, executor)
    rng = np.random.default_rng(7)
    roll = probe.node.create_publisher(Vector3Stamped, 'roll/measured', STATE_QOS)

    def noise() -> None:
        msg = Vector3Stamped()
        msg.header.stamp = probe.node.get_clock().now().to_msg()
        msg.vector.x = float(rng.normal(0.0, 1e-3))
        roll.publish(msg)
    probe.node.create_timer(0.005, noise)
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_until(executor, lambda: fvi.results is not None, 60.0), fvi.session.state
    res = fvi.results
    assert fvi.session.state == 'done' and len(fvi.session.points) == 3
    assert 'below the quality thresholds' in res.refused
    assert res.model is None and 'model' not in res.files
    assert not (res.folder / 'model.yaml').exists()
    assert (res.folder / 'points.csv').is_file() and (res.folder / 'raw.npz').is_file()
    assert 'refused' in (res.folder / 'report.md').read_text()
    assert spin_until(executor, lambda: any(
        s.level == DiagnosticStatus.ERROR and probe.values(s)['model_refused']
        for s in probe.progress), 5.0)


def test_diagnostics_while_idle_even_without_a_clock(ros_context: Any, executor: Any,
                                                     tmp_path: Path) -> None:
    # Sim time and no /clock: the node still says, once a second, that it is idle.
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True),
        Parameter('output_dir', value=str(tmp_path / 'fvi'))])
    executor.add_node(fvi)
    probe = Probe(ros_context, executor)

    def said(state: str) -> bool:
        return any(probe.values(s).get('state') == state and s.level == DiagnosticStatus.OK
                   for s in probe.diagnostics)
    assert spin_until(executor, lambda: said('unconfigured'), 10.0)
    assert fvi.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert spin_until(executor, lambda: said('inactive'), 10.0)
    assert probe.moment == []


def test_a_future_stamped_roll_is_refused_and_a_lost_roll_still_aborts(
        ros_context: Any, executor: Any, tmp_path: Path) -> None:
    # A roll sample stamped an hour ahead, then silence: refused and counted, so the sweep
    # still sees its roll measurement lost and aborts (taken, the hour-ahead stamp would
    # have been "the newest measurement" for an hour, and the moment kept going).
    from geometry_msgs.msg import Vector3Stamped
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in dict(
            count=3, f_min_hz=1.0, f_max_hz=3.0, settle_min_s=5.0, roll_timeout_s=0.3,
            output_dir=str(tmp_path / 'fvi')).items()])
    executor.add_node(fvi)
    probe = Probe(ros_context, executor)
    roll = probe.node.create_publisher(Vector3Stamped, 'roll/measured', STATE_QOS)
    ahead = [0]

    def publish() -> None:
        if ahead[0] < 0:
            return                                   # the sensor went silent
        msg = Vector3Stamped()
        msg.header.stamp = ns_to_stamp(probe.node.get_clock().now().nanoseconds + ahead[0])
        roll.publish(msg)
        if ahead[0] > 0:
            ahead[0] = -1
    probe.node.create_timer(0.005, publish)
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_until(executor, lambda: fvi.session.state == 'running' and
                      len(probe.moment) > 50, 20.0)
    ahead[0] = 3600 * 10**9
    assert spin_until(executor, lambda: fvi.session.state == 'aborted', 10.0)
    assert fvi.session.reason.startswith('roll measurement lost')
    assert fvi._gate.counts['future'] == 1
    assert spin_until(executor, lambda: any(
        probe.values(s).get('stamps_refused_future') == '1' for s in probe.progress), 5.0)
