"""The whole roll estimator the node drives: pairing, roll from displacements, the filter."""
from __future__ import annotations

from his_control.core.units import NS
from his_control.core.errors import SampleError
from his_control.core.estimation.kalman import RollEstimate, RollKalmanFilter
from his_control.core.estimation.pairing import DisplacementPairer
from his_control.core.estimation.params import RollEstimatorParams
from his_control.core.lti import TransferFunction
from his_control.core.lvdt.geometry import roll_from_displacements


class RollEstimator:
    """Pairing, roll from displacements, piston track and filter: what the node drives."""

    def __init__(self, params: RollEstimatorParams, plant_si: TransferFunction) -> None:
        self.params = params
        self.filter = RollKalmanFilter(params, plant_si)
        self.pairer = DisplacementPairer(int(round(params.pair_tolerance_s * NS)))
        self.samples_refused = 0

    def offer_displacement(self, side: str, t_ns: int, z_m: float) -> list[RollEstimate]:
        """One LVDT sample (m); the estimates it produced (none until it completes a pair).

        Raises SampleError for an unusable sample or pair (counted in ``samples_refused``).
        """
        try:
            pair = self.pairer.offer(side, t_ns, z_m)
            if pair is None:
                return []
            roll = roll_from_displacements(pair.z_left_m, pair.z_right_m,
                                           self.params.lever_arm_m)
        except SampleError:
            self.samples_refused += 1
            raise
        return [self.filter.update(pair.t_ns, roll)]

    def offer_actuator_state(self, t_ns: int, position_m: float,
                             velocity_m_s: float | None = None) -> None:
        """The piston position (m) and speed (m/s, if known) at ``t_ns``; SampleError if bad."""
        self.filter.piston.offer_state(t_ns, position_m, velocity_m_s)

    def offer_motor_command(self, speed_rad_s: float) -> None:
        """The motor speed command in force (rad/s); SampleError if non-finite."""
        self.filter.piston.offer_motor_command(speed_rad_s)

    def tick(self, t_ns: int) -> RollEstimate | None:
        """A prediction at ``t_ns`` when measurements have stopped for measurement_timeout_s."""
        last = self.filter.last_measurement_ns
        if last is None or t_ns - last <= self.params.measurement_timeout_s * NS:
            return None
        return self.filter.predict_only(t_ns)

    def set_params(self, params: RollEstimatorParams) -> None:
        """Take a run-time change; ConfigError (nothing changes) for a start-only one."""
        self.filter.set_params(params)
        self.params = params
        self.pairer.tolerance_ns = int(round(params.pair_tolerance_s * NS))

    def status(self, t_ns: int) -> str:
        """'waiting' (no measurement yet), 'tracking', 'predicting' or 'invalid' at ``t_ns``."""
        last = self.filter.last_measurement_ns
        if last is None:
            return 'waiting'
        if not self.filter.is_valid(t_ns):
            return 'invalid'
        if t_ns - last > self.params.measurement_timeout_s * NS:
            return 'predicting'
        return 'tracking'
