"""The HIS piston position over time: the known input of the roll filter's prediction."""
from __future__ import annotations

import bisect
import math

from his_control.core.units import NS
from his_control.core.errors import SampleError
from his_control.core.estimation.params import RollEstimatorParams


class PistonTrack:
    """The HIS piston position over time (m), from actuator states, for the known input.

    Between samples: linear interpolation. Past the newest sample: extrapolated with the piston
    speed (``piston_speed_source``) for at most ``max_extrapolation_s``, then held. Before the
    oldest sample kept: held. No sample yet: 0 (the actuator centred). Always clamped to
    +/- ``piston_range_m``. A sample stamped before the newest (a looping bag) restarts it.
    """

    def __init__(self, params: RollEstimatorParams) -> None:
        self.params = params
        self._t: list[int] = []
        self._x: list[float] = []
        self._state_speed: float | None = None
        self._command_speed: float | None = None
        self.refused = 0

    def offer_state(self, t_ns: int, position_m: float,
                    velocity_m_s: float | None = None) -> None:
        """An actuator state: piston position (m) and, if known, its speed (m/s)."""
        limit = self.params.piston_range_m
        if not math.isfinite(position_m) or abs(position_m) > limit:
            self.refused += 1
            raise SampleError(f'piston position {position_m} outside +/- {limit} m')
        if self._t and t_ns < self._t[-1]:
            self._t.clear()
            self._x.clear()
        self._t.append(t_ns)
        self._x.append(position_m)
        # Keep what a prediction over a gap can still ask for (gaps end at invalid_timeout_s).
        horizon = t_ns - int((self.params.invalid_timeout_s + 1.0) * NS)
        cut = bisect.bisect_left(self._t, horizon)
        if cut > 0 or len(self._t) > 100_000:
            cut = max(cut, len(self._t) - 100_000)
            del self._t[:cut]
            del self._x[:cut]
        ok = velocity_m_s is not None and math.isfinite(velocity_m_s)
        self._state_speed = float(velocity_m_s) if ok else None  # type: ignore[arg-type]

    def offer_motor_command(self, speed_rad_s: float) -> None:
        """A motor speed command (rad/s): piston speed = lead / (2 pi) * motor speed."""
        if not math.isfinite(speed_rad_s):
            self.refused += 1
            raise SampleError(f'non-finite motor speed command {speed_rad_s}')
        self._command_speed = self.params.lead_m_per_rev / (2.0 * math.pi) * speed_rad_s

    def speed_m_s(self) -> float:
        """The speed used to extrapolate past the newest sample (m/s)."""
        source = self.params.piston_speed_source
        if source == 'state' and self._state_speed is not None:
            return self._state_speed
        if source in ('state', 'command') and self._command_speed is not None:
            return self._command_speed
        return 0.0

    def position_at(self, t_ns: int) -> float:
        """Piston position (m) at ``t_ns``."""
        if not self._t:
            return 0.0
        limit = self.params.piston_range_m
        if t_ns >= self._t[-1]:
            ahead = min((t_ns - self._t[-1]) / NS, self.params.max_extrapolation_s)
            x = self._x[-1] + self.speed_m_s() * ahead
        elif t_ns <= self._t[0]:
            x = self._x[0]
        else:
            i = bisect.bisect_right(self._t, t_ns)
            t0, t1 = self._t[i - 1], self._t[i]
            f = (t_ns - t0) / (t1 - t0) if t1 > t0 else 1.0
            x = self._x[i - 1] + f * (self._x[i] - self._x[i - 1])
        return min(max(x, -limit), limit)
