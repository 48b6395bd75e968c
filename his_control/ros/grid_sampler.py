"""Clocked acquisition on a node: reads on the clock's grid of periods, stamped at the grid.

A data acquisition card samples its channels on one clock; the drivers here read sysfs IIO
files from timers, so each driver would otherwise keep the phase of its own start. The
sampler starts its periodic timer at a grid instant (a multiple of the period on the node's
clock, sim time too) and stamps each read with the grid instant nearest it. Every driver on
the same period then stamps the same instants: the two LVDTs pair in the estimator, and the
load cell's moment and the roll share the instants the FVI sweep's FFT compares (a free
running 5 ms offset is 18 degrees of phase at 10 Hz). A read that comes more than half a
period late finds its instant read already: it is skipped and counted (``late_reads``).
"""
from __future__ import annotations

from typing import Callable

from rclpy.node import Node
from rclpy.timer import Timer

from his_control.core.units import NS, grid_instant, next_grid_instant


class GridSampler:
    """Calls ``read(instant_ns, now_ns)`` once per grid instant of ``period_ns``."""

    def __init__(self, node: Node, period_ns: int, read: Callable[[int, int], None]) -> None:
        self._node = node
        self.period_ns = int(period_ns)
        self._read = read
        self.late_reads = 0
        self._last_instant = 0
        now = self._now_ns()
        self._timer: Timer | None = node.create_timer(
            (next_grid_instant(now, self.period_ns) - now) / NS, self._start)

    def _now_ns(self) -> int:
        return self._node.get_clock().now().nanoseconds

    def _start(self) -> None:
        """At a grid instant: the periodic reads start from here, then this first read."""
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
        self._timer = self._node.create_timer(self.period_ns / NS, self._tick)
        self._tick()

    def _tick(self) -> None:
        now = self._now_ns()
        instant = grid_instant(now, self.period_ns)
        if instant <= self._last_instant:
            self.late_reads += 1        # late by more than half a period: read already
            return
        self._last_instant = instant
        self._read(instant, now)

    def destroy(self) -> None:
        """Stop reading (safe twice)."""
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
            self._timer = None
