"""LqrController.reset: a (re)activation starts with no integral and no old inputs."""
from __future__ import annotations

import numpy as np
import pytest

from his_control.core.controller import LqrControllerParams, make_controller
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.core.units import NS

MS = 1_000_000


def test_reset_forgets_integral_estimate_and_piston() -> None:
    c = make_controller(from_flat(LqrControllerParams, {'mode': 'active'}),
                        load_model(config_path('models/paper_t0.yaml')).si())
    states = np.array([0.03, 0.0])
    for k in range(101):                                 # 0.5 s of a 0.03 rad roll
        c.offer_piston(0.0, NS + 5 * MS * k)
        first = c.on_estimate(NS + 5 * MS * k, True, states)
    assert first.status == 'active'
    assert c.integral == pytest.approx(0.03 * 0.5, rel=1e-9)
    counts = dict(c.count)
    c.reset()
    assert c.integral == 0.0
    t = NS + 505 * MS
    assert c.watchdog(t).status == 'stale'               # no estimate since the reset
    # The piston position of 5 ms ago is forgotten (without the reset: 'active').
    assert c.on_estimate(t, True, states).status == 'no_actuator'
    c.offer_piston(0.0, t)
    cmd = c.on_estimate(t + 5 * MS, True, states)
    # The integral starts from zero: one trapezoid from the reset's zero roll.
    assert cmd.status == 'active'
    assert c.integral == pytest.approx(0.5 * 0.03 * 0.005, rel=1e-9)
    z = np.array([0.0, 0.0, 0.03, c.integral])
    assert cmd.speed_rad_s == pytest.approx(-float(c.design.K_si @ z))
    assert c.count['active'] == counts['active'] + 1          # counts survive a reset
