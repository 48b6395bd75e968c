"""The estimator's inputs (core, no ROS): pairing the left and right displacements, refusing
impossible ones, and the piston track (the known input)."""
from __future__ import annotations

import math

import pytest

from his_control.core.errors import SampleError
from his_control.core.estimation import (DisplacementPairer, PistonTrack, RollEstimator,
                                         RollEstimatorParams)
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.core.units import NS
from his_control.resources import config_path

MS = 1_000_000


@pytest.fixture(scope='module')
def plant() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


# --- pairing --------------------------------------------------------------------------------

def test_pairing_within_tolerance() -> None:
    pairer = DisplacementPairer(tolerance_ns=1 * MS)
    assert pairer.offer('left', 100 * MS, 0.001) is None
    pair = pairer.offer('right', 100 * MS + 600_000, -0.001)
    assert pair is not None
    assert (pair.t_ns, pair.z_left_m, pair.z_right_m) == (100 * MS + 300_000, 0.001, -0.001)
    # Beyond the tolerance: no pair; the stale left goes once the right has moved on.
    assert pairer.offer('left', 105 * MS, 0.002) is None
    assert pairer.offer('right', 106 * MS + 1, -0.002) is None
    assert pairer.unmatched == 1 and pairer.waiting() == 1
    # Right arrives first this time; the next left pairs with it.
    pair = pairer.offer('left', 106 * MS, 0.003)
    assert pair is not None and pair.t_right_ns == 106 * MS + 1
    assert pairer.paired == 2 and pairer.unmatched == 1


def test_lost_samples_are_dropped_and_counted() -> None:
    pairer = DisplacementPairer(tolerance_ns=1 * MS)
    pairs = []
    for k in range(100):
        t = k * 5 * MS
        pairs.append(pairer.offer('left', t, 0.0))
        if k % 10 != 3:                       # every tenth right sample is lost
            pairs.append(pairer.offer('right', t, 0.0))
    assert sum(p is not None for p in pairs) == 90
    assert pairer.unmatched == 10 and pairer.waiting() == 0
    # One side gone: the other's samples are held at most max_waiting, then dropped.
    for k in range(100, 300):
        pairer.offer('left', k * 5 * MS, 0.0)
    assert pairer.waiting() == pairer.max_waiting
    assert pairer.unmatched == 10 + 200 - pairer.max_waiting


def test_pairing_survives_interleaving_and_time_jumps() -> None:
    pairer = DisplacementPairer(tolerance_ns=0)
    for k in range(5):                          # all lefts first, then all rights
        assert pairer.offer('left', k * 5 * MS, float(k)) is None
    got = [pairer.offer('right', k * 5 * MS, -float(k)) for k in range(5)]
    assert [p.z_left_m for p in got if p] == [0.0, 1.0, 2.0, 3.0, 4.0]
    pairer.offer('left', 10 * MS, 0.0)          # back in time on the left
    assert pairer.time_jumps == 1
    assert pairer.offer('right', 10 * MS, 0.0) is not None
    with pytest.raises(SampleError):
        pairer.offer('left', 20 * MS, math.inf)
    with pytest.raises(SampleError):
        pairer.offer('middle', 20 * MS, 0.0)


def test_impossible_displacements_are_refused(plant: TransferFunction) -> None:
    est = RollEstimator(RollEstimatorParams(), plant)
    est.offer_displacement('left', NS, 0.8)
    with pytest.raises(SampleError, match='spacing'):
        est.offer_displacement('right', NS, -0.8)   # 1.6 m apart on a 1 m sensor spacing
    assert est.samples_refused == 1 and est.filter.stats.updates == 0


# --- the piston (known input) ---------------------------------------------------------------

def test_piston_track_interpolates_extrapolates_and_clamps() -> None:
    track = PistonTrack(RollEstimatorParams(max_extrapolation_s=0.02, piston_range_m=0.05))
    assert track.position_at(NS) == 0.0
    track.offer_state(NS, 0.010, 0.5)
    track.offer_state(NS + 10 * MS, 0.020, 0.5)
    assert track.position_at(NS + 5 * MS) == pytest.approx(0.015)
    assert track.position_at(NS - 5 * MS) == pytest.approx(0.010)          # held before
    assert track.position_at(NS + 20 * MS) == pytest.approx(0.025)         # 0.5 m/s x 10 ms
    assert track.position_at(NS + 500 * MS) == pytest.approx(0.030)        # at most 20 ms
    track.offer_state(NS + 20 * MS, 0.045, 5.0)
    assert track.position_at(NS + 40 * MS) == 0.05                          # clamped
    with pytest.raises(SampleError):
        track.offer_state(NS + 30 * MS, 0.06)
    cmd = PistonTrack(RollEstimatorParams(piston_speed_source='command'))
    cmd.offer_state(NS, 0.0, 1.0)
    cmd.offer_motor_command(2.0 * math.pi * 10.0)                          # 10 rev/s
    assert cmd.position_at(NS + 10 * MS) == pytest.approx(0.005 * 10.0 * 0.01)
