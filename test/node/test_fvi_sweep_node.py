"""fvi_sweep with real rclpy against sim_rig in-process (sim time, faster than real time)."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BackgroundExecutor, spin_until, spin_while_progress

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Vector3Stamped, WrenchStamped  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.core.errors import ConfigError  # noqa: E402
from his_control.core.lti import TransferFunction  # noqa: E402
from his_control.core.model_io import load_model  # noqa: E402
from his_control.ros.fvi_sweep import RECORD_QOS, FviSweepNode  # noqa: E402
from his_control.ros.msgs import (  # noqa: E402
    CLOCK_QOS,
    STATE_QOS,
    joint_state,
    ns_to_stamp,
    stamp_to_ns,
)
from his_control.ros.sim_rig import SimRigNode  # noqa: E402
from his_control.core.units import NS  # noqa: E402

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
            lambda m: self.diagnostics.extend(s for s in m.status if s.name == 'fvi_sweep: sweep'),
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


class OwnClock:
    """The test's own sim time for a sweep without a rig: it publishes ``/clock`` and a
    roll measurement (``roll(t)``: a Vector3Stamped, or None for none) one sample at a time,
    and the next only once the sweep has had its tick for this one (its moment stamped with
    it: the probe hears it), so no sample is lost or late however slow the machine."""

    def __init__(self, probe: Probe, fvi: FviSweepNode, roll: Callable[[int], Any]) -> None:
        self.probe, self.fvi, self.roll = probe, fvi, roll
        self.clock = probe.node.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self.pub = probe.node.create_publisher(Vector3Stamped, 'roll/measured', STATE_QOS)
        self.t_ns = NS

    def wait_matched(self) -> None:
        """Until the sweep (configured) hears the clock and the roll and the probe hears
        the moment: from the first sample on nothing is lost."""
        assert spin_until(self.probe.executor, lambda: (
            self.clock.get_subscription_count() >= 1 and
            self.pub.get_subscription_count() >= 1 and
            self.fvi._pub_moment is not None and
            self.fvi._pub_moment.get_subscription_count() >= 1), 30.0)

    def run(self, until: Callable[[], bool]) -> None:
        """Sample after sample until ``until()`` (a sample's tick waited for 60 s at most)."""
        probe, fvi = self.probe, self.fvi
        while not until():
            t = self.t_ns
            self.clock.publish(ClockMsg(clock=ns_to_stamp(t)))
            msg = self.roll(t)
            if msg is not None:
                self.pub.publish(msg)
            assert spin_until(probe.executor, lambda t=t: until() or (
                fvi.session is not None and fvi.session.finished) or (
                bool(probe.moment) and probe.moment[-1][0] >= t), 60.0), \
                f'no tick of the sweep for {t / 1e9:.3f} s'
            if fvi.session is not None and fvi.session.finished and not until():
                # Done: the sweep ticks no more; the clock goes on (what it writes is not
                # paced by the clock).
                assert spin_until(probe.executor, until, 60.0)
            self.t_ns += 5_000_000


class LockStep:
    """A rig in lock step, and what paces it, on an executor of their own spun on its own
    thread (the test's executor then wakes no more often per sample than the sweep needs,
    and rebuilds a wait set without the rig's many entities).

    The pacer stands in for a controller: it answers each of the rig's samples with a zero
    speed command (the motor held, as with no controller), at once while the sweep publishes
    no moment, then once the sweep's moment for that sample is out. The rig steps on only
    after the sweep has had its tick for the sample, so every moment is applied over exactly
    the sample after its stamp, however slow the machine."""

    def __init__(self, ctx: Any) -> None:
        self._background = BackgroundExecutor(ctx, 'lock step')
        self.executor = self._background.executor
        self.node = rclpy.create_node('fvi_pacer', context=ctx)
        self.pace = 'truth'               # then 'moment', from the sweep's first one
        self._command = self.node.create_publisher(JointState, 'actuator/speed_cmd',
                                                   STATE_QOS)
        self.node.create_subscription(WrenchStamped, 'disturbance/roll_moment',
                                      self._on_moment, RECORD_QOS)
        self.node.create_subscription(JointState, 'sim/truth', self._on_truth, RECORD_QOS)
        self.executor.add_node(self.node)

    def _answer(self, pace: str, t_ns: int) -> None:
        if self.pace == pace:
            self._command.publish(joint_state(t_ns, ['his_motor'], [0.0], [0.0], [0.0]))

    def _on_moment(self, msg: WrenchStamped) -> None:
        if self.pace == 'truth':
            self.pace = 'moment'
        self._answer('moment', stamp_to_ns(msg.header.stamp))

    def _on_truth(self, msg: JointState) -> None:
        self._answer('truth', stamp_to_ns(msg.header.stamp))

    def close(self) -> None:
        """Stop the thread, destroy the nodes (the rig's physics with it), shut down; what a
        callback raised fails the test."""
        self._background.close()
        assert self._background.errors == [], self._background.errors


@pytest.fixture
def lockstep(ros_context: Any) -> Iterator[LockStep]:
    ls = LockStep(ros_context)
    try:
        yield ls
    finally:
        ls.close()


def start(ctx: Any, executor: Any, tmp_path: Path, rtf: float = 2.0,
          lockstep: LockStep | None = None,
          **overrides: Any) -> tuple[SimRigNode, FviSweepNode, Probe]:
    model = tmp_path / 'plant.yaml'
    model.write_text(f'num: {list(PLANT.num)}\nden: {list(PLANT.den)}\n'
                     'input_unit: N*m\noutput_unit: rad\n')
    # The rig's physics runs on its own thread, at its own pace, while the sweep and the
    # probe share the test's one executor: at x2 (not x5) that executor mostly keeps up with
    # the rig's 400 samples/s of sim/truth on a loaded machine (falling behind, it sees the
    # roll late on the rig's clock; roll_timeout_s of 5 s of rig time lets it catch up: a
    # lost measurement is the unit tests' and the fault suite's case, not these).
    # With a ``lockstep`` (LockStep: the rig on its executor, its pacer answering the
    # samples) the rig waits for each sample to be answered (2 s of wall time, then it steps
    # on) and runs at most ``rtf`` times real time, as fast as the sweep takes it.
    rig = SimRigNode(context=ctx, parameter_overrides=[
        Parameter('model_file', value=str(model)), Parameter('publish_clock', value=True),
        Parameter('real_time_factor', value=rtf), Parameter('lockstep', value=bool(lockstep)),
        Parameter('lockstep_timeout_s', value=2.0)])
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
    (executor if lockstep is None else lockstep.executor).add_node(rig)
    executor.add_node(fvi)
    return rig, fvi, Probe(ctx, executor)


def test_node_identifies_the_plant(ros_context: Any, executor: Any, tmp_path: Path,
                                   lockstep: LockStep) -> None:
    # The input is the moment the rig applied (sim/truth effort). In lock step each moment
    # is applied over exactly the sample after its stamp: free-running, a loaded machine
    # made the sweep's ticks late or skipped on the rig's clock (moments held 10-40 ms) and
    # lost sim/truth samples (the publisher's history overran), and the coherence fell.
    rig, fvi, probe = start(ros_context, executor, tmp_path, lockstep=lockstep,
                            input_source='joint_state', **{'fit.weighting': 'relative'})
    assert probe.transition(Transition.TRANSITION_CONFIGURE)
    # Configured but not active: for half a second of rig time nothing excites the rig
    # (the probe listens: not vacuous).
    assert spin_until(executor, lambda: fvi._pub_moment.get_subscription_count() >= 2, 10.0)
    t_configured = rig.rig.t_ns
    assert spin_until(executor, lambda: rig.rig.t_ns > t_configured + NS // 2, 60.0)
    assert probe.moment == []
    assert probe.transition(Transition.TRANSITION_ACTIVATE)
    # However long the sweep takes on this machine: it fails only if the rig's time stands
    # still for 60 s.
    assert spin_while_progress(executor, lambda: fvi.results is not None,
                               lambda: rig.rig.t_ns, 60.0), fvi.session.state
    lockstep.pace = 'truth'           # the sweep publishes no more: the rig runs on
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
    steps = {probe.values(s).get('step') for s in probe.progress}
    assert {'1', '2', '3'} <= steps
    assert all(s.level != DiagnosticStatus.ERROR for s in probe.progress)
    assert probe.diagnostics
    # The moment came on the node's (sim) clock, smoothly: ramps, no step at start or end.
    u = np.array([v for _, v in probe.moment])
    assert np.max(np.abs(u)) == pytest.approx(5.0, rel=0.01)
    assert abs(u[0]) < 0.05 and u[-1] == 0.0


def test_node_ranges_refines_and_publishes_the_plan_as_it_grows(
        ros_context: Any, executor: Any, tmp_path: Path, lockstep: LockStep) -> None:
    # Ranging and refinement through the node (issue 16): a probe of 3 lines sizes the sweep,
    # one refinement pass adds 2 lines and says the (unreachable) tolerance was not met.
    # fvi/progress carries each stage, the plan as it grows (each a new JSON holding the
    # last one's segments first, one plan_start_ns) and at the end the resonance with its
    # standard uncertainties; the node's plan is the session's, every segment that ran.
    from his_control.core.fvi import PROBE, REFINE, plan_from_json
    # Short segments (about 40 s of rig time in all): 2 s settle (4 time constants of the
    # probe's fit ask less), windows of 3 periods.
    rig, fvi, probe = start(ros_context, executor, tmp_path, lockstep=lockstep,
                            input_source='joint_state', measure_min_s=0.5, ramp_max_s=0.3, **{
                                'fit.weighting': 'relative', 'ranging.enabled': True,
                                'ranging.probe_count': 3, 'ranging.max_amplitude_nm': 10.0,
                                'ranging.settle_time_constants': 4.0,
                                'refine.enabled': True, 'refine.max_passes': 1,
                                'refine.lines_per_pass': 2, 'refine.wn_tolerance_pct': 1e-4})
    assert probe.transition(Transition.TRANSITION_CONFIGURE)
    assert spin_until(executor, lambda: fvi._pub_moment.get_subscription_count() >= 2, 10.0)
    assert probe.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_while_progress(executor, lambda: fvi.results is not None,
                               lambda: rig.rig.t_ns, 60.0), fvi.session.state
    lockstep.pace = 'truth'
    session = fvi.session
    assert session.state == 'done', session.reason
    kinds = [seg.kind for seg in session.plan.segments]
    rounds = session.planner.probe_round          # 2 if the probe had not settled
    assert kinds == [PROBE] * 3 * rounds + ['sine'] * 3 + [REFINE] * 2
    assert spin_until(executor, lambda: any(
        probe.values(s)['state'] == 'done' and probe.values(s)['resonance_hz']
        for s in probe.progress), 5.0)
    values = [probe.values(s) for s in probe.progress]
    assert {'probe', 'sweep', 'refine'} <= {v['stage'] for v in values}
    texts = [v['plan'] for v in values if v['plan_start_ns']]
    assert len({v['plan_start_ns'] for v in values if v['plan_start_ns']}) == 1
    plans = [plan_from_json(t) for i, t in enumerate(texts) if i == 0 or t != texts[i - 1]]
    assert [len(p.segments) for p in plans] == [3 * r for r in range(1, rounds + 1)] + \
        [3 * rounds + 3, 3 * rounds + 5]
    for a, b in zip(plans, plans[1:]):
        assert b.segments[:len(a.segments)] == a.segments
    assert plans[-1] == session.plan
    last = values[-1]
    res = fvi.results
    assert res is not None and res.resonance is not None and res.model is not None
    assert float(last['resonance_hz']) == pytest.approx(res.resonance.f_hz, rel=1e-7)
    assert float(last['resonance_hz_std']) > 0 and float(last['damping_ratio_std']) > 0
    assert last['resonance_within_tolerance'] == 'no'
    wn = math.sqrt(PLANT.den[2])
    assert res.resonance.wn_rad_s == pytest.approx(wn, rel=0.02)
    text = res.files['report'].read_text()
    assert 'Amplitude ranging:' in text and 'Resonance NOT known within' in text
    assert text.count('| no: probe |') == 3 * rounds
    # The moments stayed within ranging.max_amplitude_nm, the probe's at 1 N*m.
    u = np.array([v for _, v in probe.moment])
    assert np.max(np.abs(u)) <= 10.0 + 1e-9
    assert all(seg.amplitudes_nm == (1.0,) for seg in session.plan.segments[:3 * rounds])


def test_roll_limit_aborts_and_the_moment_ramps_to_zero(ros_context: Any, executor: Any,
                                                        tmp_path: Path,
                                                        lockstep: LockStep) -> None:
    # 30 N*m at the resonance would roll about 6 deg; the limit is 1 deg.
    # The measured-moment input path (the rig's applied moment) is exercised here too.
    # In lock step the sweep has its tick at every sample, so the ramp reaches zero on the
    # sample it is due (free-running, a loaded machine's late ticks made the zero late).
    rig, fvi, probe = start(ros_context, executor, tmp_path, lockstep=lockstep, count=1,
                            f_min_hz=1.5, f_max_hz=1.5, amplitude_nm=30.0,
                            roll_limit_deg=1.0, abort_ramp_s=0.3, ramp_max_s=2.0,
                            input_source='joint_state')
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_while_progress(executor, lambda: fvi.session.state == 'aborted',
                               lambda: rig.rig.t_ns, 60.0), fvi.session.state
    lockstep.pace = 'truth'           # the sweep publishes no more: the rig runs on
    assert 'beyond the limit 1 deg' in fvi.session.reason
    assert spin_until(executor, lambda: any(
        s.level == DiagnosticStatus.ERROR and 'limit' in probe.values(s)['reason']
        for s in probe.progress), 5.0)
    assert any(s.level == DiagnosticStatus.ERROR for s in probe.diagnostics)
    # Every moment the sweep published, the final zero included, has reached the probe.
    last_ns = int(fvi.session.commands.arrays()[0][-1])
    assert spin_until(executor, lambda: bool(probe.moment) and probe.moment[-1][0] >= last_ns,
                      10.0)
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
                                                      tmp_path: Path,
                                                      lockstep: LockStep) -> None:
    # Three subscribers wanted (the rig, the lock step's pacer and the probe); the probe's
    # goes away mid-sweep: the sweep aborts, and the moment it commands ramps linearly to
    # zero over abort_ramp_s (in lock step: a tick at every sample, see the roll limit).
    rig, fvi, probe = start(ros_context, executor, tmp_path, lockstep=lockstep,
                            min_subscribers=3, abort_ramp_s=0.3)
    assert fvi.trigger_configure() == fvi.trigger_activate()
    assert spin_while_progress(executor, lambda: fvi.session.state == 'running' and
                               len(probe.moment) > 100 and abs(probe.moment[-1][1]) > 0.5,
                               lambda: rig.rig.t_ns, 60.0), fvi.session.state
    sub = next(s for s in probe.node.subscriptions if s.topic_name == '/disturbance/roll_moment')
    probe.node.destroy_subscription(sub)
    assert spin_while_progress(executor, lambda: fvi.session.state == 'aborted',
                               lambda: rig.rig.t_ns, 60.0), fvi.session.state
    lockstep.pace = 'truth'           # the sweep publishes no more: the rig runs on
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
    # writes no model and says so as an ERROR. On the test's own clock (OwnClock): on a wall
    # timer, a loaded machine lost roll samples and with them a whole segment.
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True)] + [
        Parameter(k, value=v) for k, v in dict(
            count=3, f_min_hz=1.0, f_max_hz=3.0, settle_min_s=0.5, settle_periods=0.0,
            measure_periods=2, measure_min_s=0.0, ramp_max_s=0.2,
            output_dir=str(tmp_path / 'fvi')).items()])
    executor.add_node(fvi)
    probe = Probe(ros_context, executor)
    rng = np.random.default_rng(7)

    def noise(t_ns: int) -> Vector3Stamped:
        msg = Vector3Stamped()
        msg.header.stamp = ns_to_stamp(t_ns)
        msg.vector.x = float(rng.normal(0.0, 1e-3))
        return msg
    clock = OwnClock(probe, fvi, noise)
    assert fvi.trigger_configure() == TransitionCallbackReturn.SUCCESS
    clock.wait_matched()
    assert fvi.trigger_activate() == TransitionCallbackReturn.SUCCESS
    clock.run(lambda: fvi.results is not None)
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
    # On the test's own clock (OwnClock): on a wall timer, a loaded machine's late ticks
    # could lose the roll for roll_timeout_s before the hour-ahead sample was sent.
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True)] + [
        Parameter(k, value=v) for k, v in dict(
            count=3, f_min_hz=1.0, f_max_hz=3.0, settle_min_s=5.0, roll_timeout_s=0.3,
            output_dir=str(tmp_path / 'fvi')).items()])
    executor.add_node(fvi)
    probe = Probe(ros_context, executor)
    ahead = [0]

    def roll(t_ns: int) -> Vector3Stamped | None:
        if ahead[0] < 0:
            return None                              # the sensor went silent
        msg = Vector3Stamped()
        msg.header.stamp = ns_to_stamp(t_ns + ahead[0])
        if ahead[0] > 0:
            ahead[0] = -1
        return msg
    clock = OwnClock(probe, fvi, roll)
    assert fvi.trigger_configure() == TransitionCallbackReturn.SUCCESS
    clock.wait_matched()
    assert fvi.trigger_activate() == TransitionCallbackReturn.SUCCESS
    clock.run(lambda: fvi.session.state == 'running' and len(probe.moment) > 50)
    ahead[0] = 3600 * NS
    clock.run(lambda: fvi.session.state == 'aborted')
    assert fvi.session.reason.startswith('roll measurement lost')
    assert fvi._gate.counts['future'] == 1
    assert spin_until(executor, lambda: any(
        probe.values(s).get('stamps_refused_future') == '1' for s in probe.progress), 5.0)
