"""Forced vibration identification (FVI): excitation design, FRF at exact lines, the sweep.

* :mod:`.params`: :class:`FviParams`, what a sweep and its analysis are configured with;
* :mod:`.excitation`: segments of whole periods in whole samples (stepped sines, multisine);
* :mod:`.phasors`: phasors at the excited lines, the FRF points with coherence and uncertainty;
* :mod:`.session`: :class:`FviSession`, the sweep as a pure state machine on time stamps.

No simulator here: :mod:`his_control.sim.fvi_harness` runs a session on the simulated rig.
"""
from __future__ import annotations

from his_control.core.fvi.excitation import (ExcitationPlan, Segment, build_plan,
                                             check_plan, log_harmonics, multisine_lines,
                                             multisine_phases, multisine_plan, plan_from_json,
                                             plan_to_json, stepped_plan)
from his_control.core.fvi.params import (EXCITATIONS, INPUT_SAMPLINGS, INPUT_SOURCES,
                                         MODEL_UNITS, UNITS, FviParams)
from his_control.core.fvi.phasors import (FrfPoint, LinePhasors, Signal, estimate_segment,
                                          held_phasors, sampled_phasors)
from his_control.core.fvi.session import FviEvent, FviProgress, FviSession

__all__ = ['EXCITATIONS', 'INPUT_SAMPLINGS', 'INPUT_SOURCES', 'MODEL_UNITS', 'UNITS',
           'ExcitationPlan', 'FrfPoint', 'FviEvent', 'FviParams', 'FviProgress', 'FviSession',
           'LinePhasors', 'Segment', 'Signal', 'build_plan', 'check_plan', 'estimate_segment',
           'held_phasors', 'log_harmonics', 'multisine_lines', 'multisine_phases',
           'multisine_plan', 'plan_from_json', 'plan_to_json', 'sampled_phasors',
           'stepped_plan']
