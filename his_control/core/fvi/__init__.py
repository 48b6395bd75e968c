"""Forced vibration identification (FVI): excitation design, FRF at exact lines, the sweep.

* :mod:`.params`: :class:`FviParams`, what a sweep and its analysis are configured with;
* :mod:`.excitation`: segments of whole periods in whole samples (stepped sines, multisine);
* :mod:`.phasors`: phasors at the excited lines, the FRF points with coherence and uncertainty;
* :mod:`.quality`: which points a fit uses (not the probe's, above the thresholds), the fit;
* :mod:`.resonance`: the fit's resonance and response with their uncertainties;
* :mod:`.ranging`: a short probe sizes the sweep's amplitudes for an unknown rig;
* :mod:`.refine`: extra lines around the resonance until it is known within tolerance;
* :mod:`.stages`: probe, sweep, refinement passes, each decided when the last is measured;
* :mod:`.session`: :class:`FviSession`, the sweep as a pure state machine on time stamps.

No simulator here: :mod:`his_control.sim.fvi_harness` runs a session on the simulated rig.
"""
from __future__ import annotations

from his_control.core.fvi.excitation import (PROBE, REFINE, SEGMENT_KINDS, ExcitationPlan,
                                             Segment, build_plan, check_plan, fitted,
                                             log_harmonics, multisine_lines, multisine_phases,
                                             multisine_plan, plan_from_json, plan_to_json,
                                             probe_plan, stepped_plan)
from his_control.core.fvi.params import (EXCITATIONS, INPUT_SAMPLINGS, INPUT_SOURCES,
                                         MODEL_UNITS, UNITS, FviParams, RangingParams,
                                         RefineParams)
from his_control.core.fvi.phasors import (FrfPoint, LinePhasors, Signal, estimate_segment,
                                          held_phasors, sampled_phasors)
from his_control.core.fvi.quality import (below_thresholds, fit_candidates, fit_frf,
                                          noise_per_sample, passing)
from his_control.core.fvi.resonance import Resonance, resonance, response_std
from his_control.core.fvi.session import FviEvent, FviProgress, FviSession
from his_control.core.fvi.stages import StagePlanner, amplitudes_by_stage, stage_of

__all__ = ['EXCITATIONS', 'INPUT_SAMPLINGS', 'INPUT_SOURCES', 'MODEL_UNITS', 'PROBE', 'REFINE',
           'SEGMENT_KINDS', 'UNITS', 'ExcitationPlan', 'FrfPoint', 'FviEvent', 'FviParams',
           'FviProgress', 'FviSession', 'LinePhasors', 'RangingParams', 'RefineParams',
           'Resonance', 'Segment', 'Signal', 'StagePlanner', 'amplitudes_by_stage',
           'below_thresholds', 'build_plan', 'check_plan', 'estimate_segment',
           'fit_candidates', 'fit_frf', 'fitted', 'held_phasors', 'log_harmonics',
           'multisine_lines', 'multisine_phases', 'multisine_plan', 'noise_per_sample',
           'passing', 'plan_from_json', 'plan_to_json', 'probe_plan', 'resonance',
           'response_std', 'sampled_phasors', 'stage_of', 'stepped_plan']
