"""Kalman roll estimator: LVDT pairs -> roll measurement -> filter on the identified plant.

One job per module, each importing only those before it:

- ``params``: :class:`RollEstimatorParams`, which of them may change live, ``NS``.
- ``pairing``: left and right LVDT samples paired by stamp.
- ``piston``: the HIS piston position over time, the filter's known input.
- ``model``: the plant augmented with the disturbance moment d, discretised exactly.
- ``jumps``: the test for a sudden step of d (a drop).
- ``kalman``: the filter (predict, gate, fuse, jump replay, resets) and its outputs.
- ``facade``: :class:`RollEstimator`, all of it behind the calls the node makes.

Time is integer nanoseconds everywhere; no clock is read here.
"""
from __future__ import annotations

from his_control.core.estimation.facade import RollEstimator
from his_control.core.estimation.jumps import JumpBank
from his_control.core.estimation.kalman import (RESET_REASONS, FilterStats, RollEstimate,
                                                RollKalmanFilter)
from his_control.core.estimation.model import FilterModel
from his_control.core.estimation.pairing import SIDES, DisplacementPair, DisplacementPairer
from his_control.core.estimation.params import (DEFAULT_MEASUREMENT_NOISE_RAD, LIVE_PARAMS,
                                                PISTON_SPEED_SOURCES, RollEstimatorParams,
                                                check_live_change)
from his_control.core.estimation.piston import PistonTrack

__all__ = ['DEFAULT_MEASUREMENT_NOISE_RAD', 'LIVE_PARAMS', 'PISTON_SPEED_SOURCES',
           'RESET_REASONS', 'SIDES', 'DisplacementPair', 'DisplacementPairer', 'FilterModel',
           'FilterStats', 'JumpBank', 'PistonTrack', 'RollEstimate', 'RollEstimator',
           'RollEstimatorParams', 'RollKalmanFilter', 'check_live_change']
