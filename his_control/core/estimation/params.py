"""The roll estimator's parameters: defaults, ranges, and which of them may change live."""
from __future__ import annotations

from dataclasses import dataclass, fields

from his_control.core.errors import ConfigError
from his_control.core.params import Params, nested, param
from his_control.core.rate import RateCheckParams
from his_control.core.rig_description import RigDescription

#: the rig description's defaults (config/rig.yaml states the rig's own values)
RIG = RigDescription()


#: Default measured-roll noise, 1 sigma (rad), set for the simulated rig's two LVDTs
#: (config/sim_rig.yaml: 0.01 V at 100 V/m = 1e-4 m each) in phi = (z_l - z_r) / 2a at a = 0.5 m:
#: sqrt(2) * 1e-4 m / (2 * 0.5 m). Another sensor needs its own measurement_noise_rad.
DEFAULT_MEASUREMENT_NOISE_RAD = 1.4142135623730951e-4

PISTON_SPEED_SOURCES = ('state', 'command', 'none')


@dataclass(frozen=True)
class RollEstimatorParams(Params):
    """Everything the roll estimator is configured by (node ``roll_estimator``)."""

    model_file: str = param('models/paper_t0.yaml', 'plant model file (relative paths are '
                            'looked up in the package config folder); read at start only',
                            read_only=True)
    rig_file: str = param('rig.yaml', 'rig description file (lever arm, lead, moment gain, end '
                          'stops, motor limit; relative paths are looked up in the package '
                          'config folder): the defaults of the rig constants; read at start',
                          read_only=True)
    lever_arm_m: float = param(RIG.lever_arm_m, 'distance of each LVDT from the roll centre '
                               '(default: the rig file)', lo=0.01, hi=5.0, read_only=True)
    moment_gain_nm_per_m: float = param(RIG.moment_gain_nm_per_m, 'anti-roll moment of the '
                                        'HIS actuator per metre of piston travel (default: '
                                        'the rig file)',
                                        lo=0.0, lo_open=True, hi=1e7, read_only=True)
    lead_m_per_rev: float = param(RIG.lead_m_per_rev, 'ball-screw lead: piston travel per '
                                  'motor turn (piston speed from a motor speed command; '
                                  'default: the rig file)',
                                  lo=0.0, lo_open=True, hi=0.1, read_only=True)
    piston_speed_source: str = param('state', 'speed used to extrapolate the piston past its '
                                     'last sample: state (his_piston velocity, else the '
                                     'command), command (lead / 2 pi x motor speed command), '
                                     'none (hold the last position)',
                                     choices=PISTON_SPEED_SOURCES)
    max_extrapolation_s: float = param(0.05, 'the piston is extrapolated at most this far '
                                       'past its last sample, then held', lo=0.0, hi=1.0)
    piston_range_m: float = param(0.1, 'piston positions beyond +/- this are refused as '
                                  'faulty; extrapolation is clamped to it',
                                  lo=0.0, lo_open=True, hi=1.0, read_only=True)
    pair_tolerance_s: float = param(0.001, 'left and right samples are paired when their '
                                    'stamps differ by at most this', lo=0.0, hi=0.1)
    measurement_noise_rad: float = param(DEFAULT_MEASUREMENT_NOISE_RAD, 'measured roll noise, '
                                         '1 sigma (default: the rig LVDTs, 1e-4 m each)',
                                         lo=0.0, lo_open=True, hi=1.0)
    process_noise_nm_sqrt_s: float = param(0.2, 'white roll moment entering with the input: '
                                           'sqrt of its spectral density, N*m*sqrt(s)',
                                           lo=0.0, hi=1e5)
    estimate_disturbance: bool = param(True, 'estimate the roll actuator moment as a '
                                       'random-walk state (the drop test is a step of it)',
                                       read_only=True)
    disturbance_random_walk_nm_per_sqrt_s: float = param(
        10.0, 'random-walk intensity of the disturbance moment, N*m/sqrt(s)', lo=0.0, hi=1e6)
    initial_roll_sigma_rad: float = param(0.1, 'initial 1 sigma of x1 (roll angle)',
                                          lo=0.0, lo_open=True, hi=10.0)
    initial_rate_sigma_rad_s: float = param(1.0, 'initial 1 sigma of x2..xn (x2: roll rate '
                                            'less b1 w, rad/s; higher states in their units)',
                                            lo=0.0, lo_open=True, hi=1e4)
    initial_disturbance_sigma_nm: float = param(100.0, 'initial 1 sigma of the disturbance; '
                                                'also the prior 1 sigma of a jump of it',
                                                lo=0.0, lo_open=True, hi=1e6)
    gate_sigma: float = param(5.0, 'innovation gate: a measurement whose normalised '
                              'innovation exceeds this many sigma is rejected; its tail '
                              'probability also bounds the residual of a jump',
                              lo=1.0, hi=1000.0)
    outlier_timeout_s: float = param(0.05, 'after rejecting every measurement (two or more) '
                                     'for this long since the last accepted one, the filter '
                                     'restarts from the measurements', lo=1e-3, hi=60.0)
    jump_window_s: float = param(0.05, 'a step of the disturbance (a drop) is searched for '
                                 'with its onset up to this far back; 0: no jump test',
                                 lo=0.0, hi=1.0)
    jump_confirm_s: float = param(0.025, 'a step of the disturbance is declared only once it '
                                  'has been seen this long after its onset: longer than the '
                                  'wrong-way start of a non-minimum-phase plant (T0: 18 ms), '
                                  'within which a later onset fits it with the wrong sign',
                                  lo=0.0, hi=1.0)
    jump_sigma: float = param(5.0, 'a step of the disturbance is declared when the evidence '
                              'for it, 2 ln(Bayes factor), exceeds this squared',
                              lo=1.0, hi=1000.0)
    jump_outlier_sigma: float = param(3.0, 'in the jump test a rejected measurement may be an '
                                      'outlier: without a jump it costs this squared, not its '
                                      'NIS (2 ln(1/p), p = 1 %: 3.0), so a short burst of '
                                      'outliers is no evidence of a jump', lo=0.0, hi=1000.0)
    warmup_updates: int = param(10, 'accepted measurements after a (re)start before the '
                                'estimate is flagged valid', lo=1, hi=1000000)
    measurement_timeout_s: float = param(0.05, 'after this without measurements: predict '
                                         'only (growing covariance)', lo=1e-3, hi=10.0)
    invalid_timeout_s: float = param(0.5, 'after this without an accepted measurement the '
                                     'estimate is flagged invalid', lo=1e-3, hi=60.0)
    predict_rate_hz: float = param(100.0, 'rate of predictions while measurements are '
                                   'missing; also the longest prediction sub-step',
                                   lo=1.0, hi=10000.0, read_only=True)
    future_stamp_tolerance_s: float = param(0.02, 'a sample, actuator state or command stamped '
                                            'more than this ahead of the node clock is '
                                            'refused (counted)', lo=0.0, hi=1.0,
                                            read_only=True)
    #: the band of the update rate (estimates published per second of the node clock; the
    #: LVDT sample rate): its own status '<node>: update rate'
    rate_check: RateCheckParams = nested(RateCheckParams)

    def check(self) -> None:
        if self.invalid_timeout_s <= self.measurement_timeout_s:
            raise ConfigError(f'invalid_timeout_s={self.invalid_timeout_s} must exceed '
                              f'measurement_timeout_s={self.measurement_timeout_s}')
        if self.jump_window_s > 0.0 and self.jump_confirm_s >= self.jump_window_s:
            raise ConfigError(f'jump_confirm_s={self.jump_confirm_s} must be shorter than '
                              f'jump_window_s={self.jump_window_s}')


#: Parameters that may change while running; the others shape the filter and need a restart.
LIVE_PARAMS = frozenset({
    'measurement_noise_rad', 'process_noise_nm_sqrt_s', 'disturbance_random_walk_nm_per_sqrt_s',
    'gate_sigma', 'outlier_timeout_s', 'jump_window_s', 'jump_confirm_s', 'jump_sigma',
    'jump_outlier_sigma', 'warmup_updates', 'measurement_timeout_s', 'invalid_timeout_s',
    'pair_tolerance_s', 'initial_roll_sigma_rad', 'initial_rate_sigma_rad_s',
    'initial_disturbance_sigma_nm', 'piston_speed_source', 'max_extrapolation_s',
    'rate_check'})


def check_live_change(old: RollEstimatorParams, new: RollEstimatorParams) -> None:
    """Raise ConfigError naming the changed parameters that take effect only at start."""
    frozen = [f.name for f in fields(old)
              if f.name not in LIVE_PARAMS and getattr(old, f.name) != getattr(new, f.name)]
    if frozen:
        raise ConfigError(f'{", ".join(frozen)} take effect only at start: restart '
                          'roll_estimator')
