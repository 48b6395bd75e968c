"""Time units and the sampling grid (what the IIO drivers stamp their readings with)."""
from __future__ import annotations

from types import SimpleNamespace

from his_control.core.units import NS, grid_instant, next_grid_instant, stamp_ns

P = 5_000_000       # 200 Hz


def test_grid_instant_is_the_nearest_multiple_of_the_period() -> None:
    assert grid_instant(10 * P, P) == 10 * P
    assert grid_instant(10 * P + P // 2 - 1, P) == 10 * P
    assert grid_instant(10 * P + P // 2, P) == 11 * P
    assert grid_instant(10 * P - P // 2, P) == 10 * P
    # two drivers reading 1.7 ms apart around the same instant stamp it alike
    assert grid_instant(10 * P - 800_000, P) == grid_instant(10 * P + 900_000, P)


def test_next_grid_instant_is_strictly_after() -> None:
    assert next_grid_instant(0, P) == P
    assert next_grid_instant(10 * P, P) == 11 * P
    assert next_grid_instant(10 * P + 1, P) == 11 * P


def test_stamp_ns() -> None:
    assert stamp_ns(SimpleNamespace(sec=2, nanosec=5)) == 2 * NS + 5
