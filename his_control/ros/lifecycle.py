"""A managed (lifecycle) node that survives any lifecycle request.

rclpy 7.1.6 hands a transition request straight to the rcl state machine: one that is not
available from the current state (configure while active, activate while unconfigured, an
intermediate transition id, an unknown id) raises ``RCLError: Transition is not registered``
out of the ``~/change_state`` service callback or ``trigger_*()``, and the executor dies with
the node (upstream ros2/rclpy#1209). A dead sweep stops publishing at once: the moment steps
to zero without its abort ramp and nothing is written.

:class:`ManagedNode` is a ``LifecycleNode`` whose requests go through
:meth:`ManagedNode.request_transition`: a transition not available from the current state is
refused (logged, nothing runs, ``success=false`` on the service, FAILURE from ``trigger_*``);
an available one runs as rclpy would run it, and an exception in a transition callback is
logged with its reason (rclpy swallows it) and handled as an ERROR return (the node goes
through ``on_error``). Used by ``lqr_controller`` and ``fvi_sweep``.
"""
from __future__ import annotations

import threading
from typing import Any, Callable

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

#: The shutdown transition of each primary state (``trigger_shutdown``).
_SHUTDOWN = {'unconfigured': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
             'inactive': Transition.TRANSITION_INACTIVE_SHUTDOWN,
             'active': Transition.TRANSITION_ACTIVE_SHUTDOWN}

TransitionCallback = Callable[[LifecycleState], TransitionCallbackReturn]


class ManagedNode(LifecycleNode):
    """``LifecycleNode`` that refuses, instead of raising on, a transition it cannot take."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        # One transition at a time (a multi-threaded executor, or trigger_* from a thread).
        self._transition_lock = threading.RLock()
        service = getattr(self, '_service_change_state', None)
        if service is not None:
            # rclpy's own callback raises on an unavailable transition: replace it.
            service.callback = self._on_change_state

    # --- state ----------------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        """The current state's label ('unconfigured', 'inactive', 'active', 'finalized')."""
        return str(self._state_machine.current_state[1])

    def available_transitions(self) -> dict[int, str]:
        """The transitions the current state has, id -> label."""
        return {int(t[0]): str(t[1]) for t in self._state_machine.available_transitions}

    # --- requests -------------------------------------------------------------------------
    def request_transition(self, transition: int | str) -> TransitionCallbackReturn:
        """Take the transition (id or label) if the current state has it, else refuse it.

        SUCCESS, FAILURE or ERROR as the transition callback returned; FAILURE, with a
        warning and nothing run, for a transition the current state does not have.
        """
        with self._transition_lock:
            state = self.lifecycle_state
            available = self.available_transitions()
            if isinstance(transition, str):
                ids = [i for i, label in available.items() if label == transition]
                transition_id = ids[0] if ids else None
            else:
                transition_id = transition if transition in available else None
            if transition_id is None:
                offered = ', '.join(f'{label} ({i})' for i, label in sorted(available.items()))
                self.get_logger().warning(
                    f'lifecycle request {transition!r} refused: not a transition of state '
                    f'{state} (available: {offered or "none"})', throttle_duration_sec=1.0)
                return TransitionCallbackReturn.FAILURE
            try:
                return self._run_transition(transition_id)
            except _rclpy.RCLError as exc:    # the state machine refused it after all
                self.get_logger().error(f'lifecycle transition {available[transition_id]} '
                                        f'failed in state {state}: {exc}')
                return TransitionCallbackReturn.FAILURE

    def trigger_configure(self) -> TransitionCallbackReturn:
        return self.request_transition(Transition.TRANSITION_CONFIGURE)

    def trigger_cleanup(self) -> TransitionCallbackReturn:
        return self.request_transition(Transition.TRANSITION_CLEANUP)

    def trigger_activate(self) -> TransitionCallbackReturn:
        return self.request_transition(Transition.TRANSITION_ACTIVATE)

    def trigger_deactivate(self) -> TransitionCallbackReturn:
        return self.request_transition(Transition.TRANSITION_DEACTIVATE)

    def trigger_shutdown(self) -> TransitionCallbackReturn:
        with self._transition_lock:
            return self.request_transition(_SHUTDOWN.get(self.lifecycle_state, 'shutdown'))

    def _on_change_state(self, req: ChangeState.Request,
                         resp: ChangeState.Response) -> ChangeState.Response:
        # As rclpy: a label, when given, names the transition; else the id.
        transition: int | str = req.transition.label or int(req.transition.id)
        resp.success = self.request_transition(transition) == TransitionCallbackReturn.SUCCESS
        return resp

    # --- running a transition -------------------------------------------------------------
    def _run_transition(self, transition_id: int) -> TransitionCallbackReturn:
        """rclpy's sequence: enter the transition state, run its callback, leave it by the
        result (through on_error on ERROR)."""
        sm = self._state_machine
        start = LifecycleState(state_id=sm.current_state[0], label=sm.current_state[1])
        sm.trigger_transition_by_id(transition_id, True)
        result = self._run_callback(sm.current_state[0], start)
        sm.trigger_transition_by_label(result.to_label(), True)
        if result == TransitionCallbackReturn.ERROR:
            error_result = self._run_callback(sm.current_state[0], start)
            sm.trigger_transition_by_label(error_result.to_label(), True)
        return result

    def _run_callback(self, state_id: int, start: LifecycleState) -> TransitionCallbackReturn:
        callback: TransitionCallback | None = self._callbacks.get(state_id)
        if callback is None:
            return TransitionCallbackReturn.SUCCESS
        name = getattr(callback, '__name__', 'transition callback')
        try:
            result = callback(start)
        except Exception as exc:  # noqa: BLE001 (rclpy would swallow it without a word)
            self.get_logger().error(f'{name} raised {type(exc).__name__}: {exc}')
            return TransitionCallbackReturn.ERROR
        if not isinstance(result, TransitionCallbackReturn):
            self.get_logger().error(f'{name} returned {result!r}, not a '
                                    'TransitionCallbackReturn')
            return TransitionCallbackReturn.ERROR
        return result


class OutputNode(ManagedNode):
    """A managed node that drives an output (the motor drive, the roll actuator): whatever
    ends its work (cleanup, error, shutdown, Ctrl-C or SIGTERM through :meth:`stop`, the
    node destroyed) brings the output to rest and releases its device, once.

    A subclass implements :meth:`_release` (halt, then close) and :meth:`_estop_now`, holds
    its guard (a :class:`his_control.core.command_gate.HeldCommand`) as ``guard``, wires
    ``actuator/estop`` and ``~/estop`` to :meth:`_on_estop` and :meth:`_on_estop_service`,
    and calls :meth:`_armed` when a configure has opened the device again.
    """

    guard: Any

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        self._stopped_for_good = False
        super().__init__(node_name, **kwargs)

    def _release(self) -> None:
        """Bring the output to rest and close the device; safe when nothing is open."""
        raise NotImplementedError

    def _on_estop(self, msg: Any) -> None:
        """``actuator/estop`` (std_msgs/Bool): true latches the e-stop; its state is kept."""
        self.guard.estop_asserted(bool(msg.data), 'actuator/estop')
        if msg.data:
            self._estop_now()

    def _on_estop_service(self, _req: Any, res: Any) -> Any:
        """``~/estop`` (std_srvs/Trigger): latch the e-stop."""
        self.guard.latch_estop('~/estop')
        self._estop_now()
        res.success, res.message = True, 'e-stop latched: ~/reset_estop to clear it'
        return res

    def _estop_now(self) -> None:
        """Bring the output to rest at once (the e-stop just latched)."""
        raise NotImplementedError

    def _armed(self) -> None:
        """A configure opened the device: a later :meth:`stop` releases it again."""
        self._stopped_for_good = False

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.stop()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def stop(self) -> None:
        """Bring the output to rest and release the device (Ctrl-C, SIGTERM, shutdown);
        safe twice."""
        if self._stopped_for_good:
            return
        self._stopped_for_good = True
        self._release()

    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()
