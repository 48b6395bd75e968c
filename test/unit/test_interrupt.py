"""orchestration.operator.Interrupt: a job's Ctrl-C raised at a safe point of a wait."""
from __future__ import annotations

import signal

import pytest

pytest.importorskip('rclpy')

from his_control.orchestration.operator import Interrupt  # noqa: E402


def test_a_ctrl_c_during_a_wait_is_raised_by_the_wait_not_the_handler() -> None:
    it = Interrupt()
    it.waiting = 1                      # inside GraphOperator.wait
    it(signal.SIGINT, None)             # noted only: no exception inside whatever ran
    assert it.pending
    with pytest.raises(KeyboardInterrupt):
        it.check()                      # the wait's next slice
    it.check()                          # raised once


def test_outside_a_wait_and_a_second_ctrl_c_raise_at_once() -> None:
    it = Interrupt()
    with pytest.raises(KeyboardInterrupt):
        it(signal.SIGINT, None)         # no wait: e.g. building the report
    it.waiting = 1
    it(signal.SIGINT, None)
    with pytest.raises(KeyboardInterrupt):
        it(signal.SIGINT, None)         # the second before the wait raised the first
    assert not it.pending
