"""The parameters of a forced vibration identification: excitation, timing, safety, the fit.

What the sweep and the offline analysis need; the node ``fvi_sweep`` adds its topics, message
intake, output folder and start-up (:class:`his_control.ros.fvi_sweep.FviSweepParams`).
"""
from __future__ import annotations

from dataclasses import dataclass

from his_control.core.errors import ConfigError
from his_control.core.params import Params, nested, param
from his_control.core.tf_fit import FitParams

EXCITATIONS = ('stepped', 'multisine')
INPUT_SOURCES = ('commanded', 'joint_state')
INPUT_SAMPLINGS = ('hold_before', 'point')
MODEL_UNITS = ('si', 'paper')
#: Model file units for MODEL_UNITS: (input, output).
UNITS = {'si': ('N*m', 'rad'), 'paper': ('kN*m', 'deg')}


@dataclass(frozen=True)
class RangingParams(Params):
    """Amplitude ranging: a short probe sizes the sweep for a rig nobody has identified
    (:mod:`his_control.core.fvi.ranging`)."""

    enabled: bool = param(False, 'probe the rig first (a few lines at probe_amplitude_nm), '
                          'then size each line (stepped) or the peak (multisine) from the '
                          "probe's fit and noise; off: amplitude_nm as given")
    probe_count: int = param(5, 'probe frequencies (stepped) or lines (multisine), '
                             'log-spaced over the band', lo=2, hi=100)
    probe_amplitude_nm: float = param(1.0, 'probe moment: sine amplitude (stepped) or peak '
                                      '(multisine); small: the rig is unknown', lo=0.0,
                                      lo_open=True, hi=1e6)
    probe_periods: int = param(2, 'whole periods each probe line is measured over', lo=2,
                               hi=100000)
    probe_rounds: int = param(3, 'probe rounds at most: a probe too weak to fit (too few '
                              'lines above the noise) is run again at up to 10 times its '
                              'moment, for target_roll_deg on its largest line, within '
                              'max_amplitude_nm; one that settled less than 3/4 of what its '
                              'own fit asks is run again settled so', lo=1, hi=20)
    target_roll_deg: float = param(1.0, 'roll amplitude each line (stepped), or the peak roll '
                                   '(multisine), is sized for', lo=0.0, lo_open=True, hi=90.0)
    limit_margin: float = param(0.5, "the roll predicted with the probe fit's upper bound "
                                '(|G| + 2 u(G)) stays within (1 - margin) roll_limit_deg',
                                lo=0.0, hi=0.95)
    max_amplitude_nm: float = param(50.0, 'never more moment than this (sine amplitude or '
                                    'multisine peak), whatever the probe says', lo=0.0,
                                    lo_open=True, hi=1e6)
    min_snr_db: float = param(40.0, "each line's SNR, 20 log10(|G| / u(G)) predicted from the "
                              "probe's noise, at least this: the amplitude is raised (within "
                              'the limits), then the window lengthened', lo=-100.0, hi=200.0)
    max_measure_s: float = param(20.0, 'a window is lengthened for min_snr_db up to this long '
                                 '(s)', lo=0.0, hi=1e5)
    settle_time_constants: float = param(8.0, 'settle at least this many time constants '
                                         '1 / (zeta w_n) of the least damped pole the probe '
                                         'found, its damping taken 2 u low (at most halved; '
                                         'e^-8: 3e-4 of the transient left); 0: settle_min_s '
                                         'alone', lo=0.0, hi=1000.0)


@dataclass(frozen=True)
class RefineParams(Params):
    """Refinement: extra lines around the resonance after the first pass, until its natural
    frequency and damping are known within tolerance (:mod:`his_control.core.fvi.refine`)."""

    enabled: bool = param(False, 'after the sweep, add lines around the resonance where the '
                          "fit's uncertainty is largest, pass after pass, until within "
                          'tolerance or max_passes')
    wn_tolerance_pct: float = param(0.1, 'done when the natural frequency is known within '
                                    'this (expanded uncertainty, 2 standard uncertainties, '
                                    '% of f_n)', lo=0.0, lo_open=True, hi=100.0)
    damping_tolerance_pct: float = param(2.0, 'and the damping ratio within this (2 standard '
                                         'uncertainties, % of zeta)', lo=0.0, lo_open=True,
                                         hi=1000.0)
    max_passes: int = param(3, 'at most this many extra passes; then the report says the '
                            'tolerance was not reached', lo=1, hi=100)
    lines_per_pass: int = param(4, 'lines added per pass', lo=1, hi=100)
    span_bandwidths: float = param(3.0, 'lines within this many half-power half-bandwidths '
                                   '(zeta f_n) of the natural frequency', lo=0.1, hi=1000.0)


@dataclass(frozen=True)
class FviParams(Params):
    """The forced vibration identification (the sweep and the offline analysis)."""

    excitation: str = param('stepped', 'stepped: one sine per frequency; multisine: all '
                            'lines at once (periodic, low crest factor)', choices=EXCITATIONS)
    count: int = param(20, 'frequencies (stepped) or lines (multisine), log-spaced',
                       lo=1, hi=1000)
    f_min_hz: float = param(0.1, 'lowest frequency (multisine: its base frequency)',
                            lo=1e-3, hi=1e4)
    f_max_hz: float = param(10.0, 'highest frequency', lo=1e-3, hi=1e4)
    amplitude_nm: float = param(5.0, 'roll moment: sine amplitude (stepped) or peak '
                                '(multisine)', lo=0.0, lo_open=True, hi=1e6)
    settle_periods: float = param(1.0, 'stepped: after the ramp-in wait at least this many '
                                  'periods before measuring', lo=0.0, hi=1e4)
    settle_min_s: float = param(8.0, 'and at least this long: the transient decays in time, '
                                'not in periods (multisine: this alone)', lo=0.0, hi=1e5)
    measure_periods: int = param(4, 'whole periods measured (multisine: base periods); two or '
                                 'more for the coherence', lo=2, hi=100000)
    measure_min_s: float = param(2.0, 'measure at least this long (periods rounded up)',
                                 lo=0.0, hi=1e5)
    ramp_periods: float = param(2.0, 'raised-cosine ramp in and out, periods of the segment',
                                lo=0.0, hi=1e4)
    ramp_max_s: float = param(2.0, 'a ramp lasts at most this long', lo=0.0, hi=1e4)
    sample_rate_hz: float = param(200.0, 'rate of the roll measurement: a window holds whole '
                                  'samples at this rate', lo=1.0, hi=1e6)
    publish_rate_hz: float = param(200.0, 'rate the roll moment is published at', lo=1.0,
                                   hi=1e6)
    roll_limit_deg: float = param(6.0, 'safety: |roll| beyond this aborts the sweep',
                                  lo=0.0, lo_open=True, hi=90.0)
    abort_ramp_s: float = param(0.5, 'on abort the moment ramps linearly to zero over this '
                                'time', lo=0.0, hi=60.0)
    roll_timeout_s: float = param(0.5, 'abort when the newest roll measurement is older than '
                                  'this', lo=1e-3, hi=60.0)
    start_timeout_s: float = param(10.0, 'abort when no roll measurement arrives, or fewer '
                                   'than min_subscribers listen, within this time of the '
                                   'start', lo=1e-3, hi=3600.0)
    min_subscribers: int = param(1, 'excite only while the moment has at least this many '
                                 'matched subscribers (the rig); fewer mid-sweep aborts with '
                                 'the ramp (0: do not wait)', lo=0, hi=1000)
    input_source: str = param('commanded', 'commanded: the published moment, held; '
                              'joint_state: a measured moment (effort of input_joint on '
                              'input_topic)', choices=INPUT_SOURCES)
    input_sampling: str = param('hold_before', 'measured moment: hold_before (each value was '
                                'in force over the interval before its stamp, as sim_rig '
                                'reports it) or point (samples of a smooth moment)',
                                choices=INPUT_SAMPLINGS)
    model_units: str = param('si', 'units of the identified model file: si (rad per N*m) '
                             "or paper (deg per kN*m, the paper's T0)", choices=MODEL_UNITS)
    reference_model: str = param('', 'model file drawn beside the fit and compared '
                                 '(empty: none)')
    fit: FitParams = nested(FitParams)
    ranging: RangingParams = nested(RangingParams)
    refine: RefineParams = nested(RefineParams)

    def check(self) -> None:
        if self.f_max_hz < self.f_min_hz:
            raise ConfigError(f'f_max_hz={self.f_max_hz} is below f_min_hz={self.f_min_hz}')
        if self.count > 1 and self.f_max_hz == self.f_min_hz:
            raise ConfigError(f'count={self.count} frequencies need f_max_hz > f_min_hz')
        for name in ('sample_rate_hz', 'publish_rate_hz'):
            rate = getattr(self, name)
            if self.f_max_hz >= 0.25 * rate:
                raise ConfigError(f'f_max_hz={self.f_max_hz} needs {name} above '
                                  f'{4.0 * self.f_max_hz} (4 samples a period or more)')
        r = self.ranging
        if r.enabled:
            safe = self.roll_limit_deg * (1.0 - r.limit_margin)
            if r.target_roll_deg > safe:
                raise ConfigError(f'ranging.target_roll_deg={r.target_roll_deg} is beyond '
                                  f'{safe:g} deg, what roll_limit_deg={self.roll_limit_deg} '
                                  f'leaves with ranging.limit_margin={r.limit_margin}')
            if r.probe_amplitude_nm > r.max_amplitude_nm:
                raise ConfigError(f'ranging.probe_amplitude_nm={r.probe_amplitude_nm} '
                                  f'exceeds ranging.max_amplitude_nm={r.max_amplitude_nm}')
            over = self.fit.overparameterised(r.probe_count)
            if over:
                raise ConfigError(f'ranging.probe_count={r.probe_count}: the probe is fitted '
                                  f'with the sweep\'s orders: {over}')
