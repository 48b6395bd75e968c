"""The simulated rig (DESIGN.md section 3): roll path, HIS actuator, circuits, LVDTs, drops.

Linear part, stepped exactly (zero-order hold over one physics step, matrix exponential):

    x_p' = A_p x_p + B_p w,        phi = C_p x_p + D_p w     (the configured plant, SI)
    w    = d - g x_a                                          (net roll moment, N·m)
    w_m' = (sat(u) - w_m) / tau                               (motor speed loop, rad/s)
    x_a' = (lead / 2 pi) w_m                                  (ball screw, m)

``d`` is the roll actuator's moment (the disturbance), ``g x_a`` the anti-roll moment of the
HIS actuator: a positive piston travel opposes a positive roll. The travel limits are end
stops: the piston is clamped and the motor stalls against them.
Circuit pressures: ``p1,2 = p0 +/- dp/2`` with ``dp = k_roll phi + g x_a / c_m``: the passive
HIS resists roll with a pressure difference, and the actuator adds its own.

The plant (``plant``): ``transfer_function``, the model file realised in observability form
(x_p[0] is the roll angle), or ``half_car``, the 8-state roll-plane half-car of the paper's
eq. 1-5 (:mod:`his_control.sim.half_car`, x_p = [x1..x4, x1'..x4'], input the net body
moment w, output (x3 - x4)/(2a)). Either is augmented with the actuator by
:func:`his_control.core.actuator.augment_plant`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from his_control.core import paper
from his_control.core.actuator import ActuatorParams, CircuitParams, augment_plant
from his_control.core.command_gate import CommandGate
from his_control.core.errors import ConfigError
from his_control.core.lti import (FloatArray, TransferFunction, observability_form, ss_to_tf,
                                  step_peak_ss, zoh)
from his_control.core.lvdt.geometry import displacements
from his_control.core.params import Params, nested, param
from his_control.sim.half_car import HalfCarParams, release_state, roll_moment_plant
from his_control.sim.lvdt_sensor import LvdtFaultParams, LvdtSensorSim, LvdtSimParams
from his_control.sim.rig_devices import DeviceFaultParams, RigDeviceParams
from his_control.core.units import NS


DROP_MODES = ('step', 'release')
#: The rig's plant: the model file's transfer function, or the physical half-car.
PLANTS = ('transfer_function', 'half_car')


@dataclass(frozen=True)
class DropParams(Params):
    """The drop test: a step of roll moment, or release from a held roll angle."""

    mode: str = param('step', 'step: sudden roll moment; release: let go from an angle',
                      choices=DROP_MODES)
    target_peak_deg: float = param(paper.DROP_PEAK_DEG['passive'], 'step mode: size the '
                                   'moment so the passive rig peaks at this roll angle',
                                   lo=0.0, lo_open=True, hi=45.0)
    moment_nm: float = param(0.0, 'step mode: moment to apply; 0 sizes it from '
                             'target_peak_deg', lo=-1e6, hi=1e6)
    release_angle_deg: float = param(paper.DROP_PEAK_DEG['passive'],
                                     'release mode: roll angle held before release',
                                     lo=-45.0, hi=45.0)
    hold_s: float = param(1.0, 'release mode: the frame is held at the angle (the crane) '
                          'this long before it is let go', lo=0.0, hi=60.0)


@dataclass(frozen=True)
class SimRigParams(Params):
    """Everything the simulated rig is configured by (node ``sim_rig``)."""

    model_file: str = param('models/paper_t0.yaml', 'plant model file (relative paths are '
                            'looked up in the package config folder)', read_only=True)
    rig_file: str = param('rig.yaml', 'rig description file (lever arm, lead, moment gain, end '
                          'stops, motor limit; relative paths are looked up in the package '
                          'config folder): the defaults of the rig constants; read at start',
                          read_only=True)
    plant: str = param('transfer_function', 'transfer_function: the model file; half_car: '
                       'the 8-state roll-plane half-car (half_car.*), model file unused',
                       choices=PLANTS, read_only=True)
    physics_rate_hz: float = param(1000.0, 'physics step rate', lo=10.0, hi=100000.0,
                                   read_only=True)
    publish_rate_hz: float = param(200.0, 'rate of LVDT samples and every other output',
                                   lo=1.0, hi=10000.0, read_only=True)
    real_time_factor: float = param(1.0, 'sim seconds per wall second (needs publish_clock '
                                    'when not 1)', lo=0.01, hi=1000.0, read_only=True)
    publish_clock: bool = param(False, 'publish /clock from sim time (for use_sim_time '
                                'nodes and faster than real time)', read_only=True)
    disturbance_timeout_s: float = param(0.5, 'a disturbance moment older than this is '
                                         'dropped to zero', lo=1e-3, hi=100.0, read_only=True)
    lockstep: bool = param(False, 'sim time only: after each sample wait for a speed command '
                           'stamped at or after it (and, while roll moments come one a '
                           'sample, for its moment) before stepping on (a closed loop that '
                           'runs faster than real time without the graph\'s latency)',
                           read_only=True)
    lockstep_timeout_s: float = param(0.1, 'lockstep: wall time to wait for the command, '
                                      'then step on and count a miss', lo=1e-3, hi=10.0,
                                      read_only=True)
    future_stamp_tolerance_s: float = param(0.02, 'a command or disturbance stamped more '
                                            'than this ahead of the rig\'s clock is refused',
                                            lo=0.0, hi=1.0, read_only=True)
    actuator: ActuatorParams = nested(ActuatorParams, read_only=True)
    circuit: CircuitParams = nested(CircuitParams, read_only=True)
    lvdt: LvdtSimParams = nested(LvdtSimParams, read_only=True)
    fault_left: LvdtFaultParams = nested(LvdtFaultParams)
    fault_right: LvdtFaultParams = nested(LvdtFaultParams)
    drop: DropParams = nested(DropParams)
    half_car: HalfCarParams = nested(HalfCarParams, read_only=True)
    devices: RigDeviceParams = nested(RigDeviceParams, read_only=True)
    device_faults: DeviceFaultParams = nested(DeviceFaultParams)

    def check(self) -> None:
        ratio = self.physics_rate_hz / self.publish_rate_hz
        if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f'physics_rate_hz={self.physics_rate_hz} must be a whole '
                              f'multiple of publish_rate_hz={self.publish_rate_hz}')
        if self.real_time_factor != 1.0 and not self.publish_clock:
            raise ConfigError(f'real_time_factor={self.real_time_factor}: running off real '
                              'time needs publish_clock: true')
        if self.lockstep and not self.publish_clock:
            raise ConfigError('lockstep needs publish_clock: true (it runs on sim time)')

    @property
    def steps_per_publish(self) -> int:
        """Physics steps between two published samples."""
        return int(round(self.physics_rate_hz / self.publish_rate_hz))


@dataclass(frozen=True)
class RigOutputs:
    """One published sample of the rig (SI units). LVDT voltage None: the sensor dropped out."""

    t_ns: int
    roll_rad: float
    roll_rate_rad_s: float
    piston_m: float
    piston_speed_m_s: float
    motor_angle_rad: float
    motor_speed_rad_s: float
    motor_command_rad_s: float
    his_moment_nm: float
    disturbance_nm: float
    p1_pa: float
    p2_pa: float
    z_left_m: float
    z_right_m: float
    lvdt_left_v: float | None
    lvdt_right_v: float | None


class RigSimulator:
    """The whole rig, stepped at ``physics_rate_hz``; time is kept in integer nanoseconds."""

    def __init__(self, params: SimRigParams, plant_si: TransferFunction | None,
                 start_ns: int = NS) -> None:
        """Build the rig at rest at time ``start_ns`` (> 0: a zero stamp means unstamped).

        ``plant_si`` is the model file's plant (rad per N·m); with ``plant: half_car`` it is
        not used (may be None) and ``self.plant_si`` becomes the half-car's exact transfer
        function (8th order).
        """
        if params.plant == 'half_car':
            plant_ss = roll_moment_plant(params.half_car)
            poles = np.linalg.eigvals(plant_ss.A)
            if not np.all(poles.real < 0.0):
                raise ConfigError('the half-car is unstable: poles '
                                  f'{np.round(poles, 4).tolist()}')
            plant_si = ss_to_tf(plant_ss)
            # Release: the body held at the angle, the wheels in equilibrium under it.
            self._hold_unit = release_state(params.half_car, 1.0)
        else:
            if plant_si is None:
                raise ConfigError('plant transfer_function: the model file\'s plant is needed')
            if not plant_si.is_stable():
                raise ConfigError('the plant model is unstable: poles '
                                  f'{np.round(plant_si.poles(), 4).tolist()}')
            plant_ss = observability_form(plant_si)
            # Release: x_p = [phi0, 0, ...] is the zero-rate state at the angle (lti.py).
            self._hold_unit = np.zeros(plant_ss.n_states)
            self._hold_unit[0] = 1.0
        self.params = params
        self.plant_si = plant_si
        self.plant_ss = plant_ss
        self.dt_ns = int(round(NS / params.physics_rate_hz))
        self.ss = augment_plant(plant_ss, params.actuator)
        self._n = self.ss.n_states - 2
        self._phi, self._gam = zoh(self.ss.A, self.ss.B, self.dt_ns / NS)
        # Roll rate = C_p (A_p x_p + B_p w): exact for strictly proper plants.
        self._rate_row = (plant_ss.C @ plant_ss.A)[0]
        self._rate_d = float((plant_ss.C @ plant_ss.B)[0, 0])
        tol = params.future_stamp_tolerance_s
        self.command_gate = CommandGate(params.actuator.command_timeout_s, tol)
        self.disturbance_gate = CommandGate(params.disturbance_timeout_s, tol)
        self.drop_moment_nm = self.resolve_drop_moment(params.drop)
        self.t_ns = start_ns
        self.reset()

    def resolve_drop_moment(self, drop: DropParams) -> float:
        """The step moment (N·m) for ``drop``: as given, or sized from target_peak_deg."""
        if drop.moment_nm != 0.0:
            return drop.moment_nm
        peak, _ = step_peak_ss(self.plant_ss)
        return math.radians(drop.target_peak_deg) / peak

    def reset(self) -> None:
        """Everything at rest, actuator centred, no drop, no command; time goes on."""
        self.x = np.zeros(self.ss.n_states)
        self.scenario_moment_nm = 0.0
        self.drop_start_ns: int | None = None
        self._hold: np.ndarray | None = None
        self.command_gate.clear()
        self.disturbance_gate.clear()
        rng = np.random.default_rng(self.params.lvdt.seed)
        self.lvdt_left = LvdtSensorSim(self.params.lvdt, rng)
        self.lvdt_right = LvdtSensorSim(self.params.lvdt, rng)
        self.lvdt_left.set_fault(self.params.fault_left)
        self.lvdt_right.set_fault(self.params.fault_right)
        self._u = 0.0
        self._d = 0.0

    def set_faults(self, left: LvdtFaultParams, right: LvdtFaultParams) -> None:
        """Change the injected LVDT faults."""
        self.lvdt_left.set_fault(left)
        self.lvdt_right.set_fault(right)

    def start_drop(self, mode: str | None = None) -> float:
        """Start a drop test; returns the moment (step, N·m) or the angle (release, rad).

        Step: the moment applies from now (``drop_start_ns`` = now). Release: the crane lifts
        the frame to the angle at once and holds it there, at rest, for ``drop.hold_s``; the
        drop is the instant it lets go (``drop_start_ns`` = now + hold).
        """
        mode = mode or self.params.drop.mode
        if mode == 'step':
            self.drop_start_ns = self.t_ns
            self.scenario_moment_nm = self.drop_moment_nm
            return self.drop_moment_nm
        if mode == 'release':
            angle = math.radians(self.params.drop.release_angle_deg)
            self.scenario_moment_nm = 0.0
            self._hold = angle * self._hold_unit
            self.x[:self._n] = self._hold
            self.drop_start_ns = self.t_ns + int(round(self.params.drop.hold_s * NS))
            if self.drop_start_ns <= self.t_ns:
                self._hold = None
            return angle
        raise ConfigError(f'drop mode {mode!r}: must be one of {", ".join(DROP_MODES)}')

    def let_go(self) -> bool:
        """The crane lets go of a held frame now (release mode, before its ``hold_s`` is up);
        False when nothing is held."""
        if self._hold is None or self.drop_start_ns is None or self.drop_start_ns <= self.t_ns:
            return False
        self.drop_start_ns = self.t_ns
        return True

    @property
    def drop_active(self) -> bool:
        """True from the drop instant on (the step applied, or the frame let go)."""
        return self.drop_start_ns is not None and self.t_ns >= self.drop_start_ns

    def offer_command(self, speed_rad_s: float, stamp_ns: int,
                      receipt_ns: int | None = None) -> None:
        """A motor speed command; SampleError (and ignored) when non-finite, unstamped,
        stamped ahead of the rig's clock, stale or older than the one in force.

        The rig's clock is its time ``t_ns``, or ``receipt_ns`` when later (real time: the
        node clock at receipt, which the stepped time trails by up to a sample)."""
        now = self.t_ns if receipt_ns is None else max(self.t_ns, receipt_ns)
        self.command_gate.offer(speed_rad_s, stamp_ns, now)

    def offer_disturbance(self, moment_nm: float, stamp_ns: int,
                          receipt_ns: int | None = None) -> None:
        """A roll actuator moment; refused (SampleError) as :meth:`offer_command`."""
        now = self.t_ns if receipt_ns is None else max(self.t_ns, receipt_ns)
        self.disturbance_gate.offer(moment_nm, stamp_ns, now)

    def step(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics steps with the commands in force."""
        act = self.params.actuator
        lim = act.travel_limit_m
        k_m = self._n
        k_a = self._n + 1
        for _ in range(n_steps):
            u = self.command_gate.current(self.t_ns)
            u = min(max(u, -act.max_speed_rad_s), act.max_speed_rad_s)
            d = self.disturbance_gate.current(self.t_ns) + self.scenario_moment_nm
            self._u, self._d = u, d
            self.x = self._phi @ self.x + self._gam @ np.array([d, u])
            self.t_ns += self.dt_ns
            if self._hold is not None:
                # Held by the crane: the frame stays at the angle, at rest, until let go.
                if self.drop_start_ns is not None and self.t_ns <= self.drop_start_ns:
                    self.x[:self._n] = self._hold
                else:
                    self._hold = None
            xa = self.x[k_a]
            if xa > lim or xa < -lim:
                self.x[k_a] = lim if xa > 0 else -lim
                if self.x[k_m] * xa > 0.0:
                    self.x[k_m] = 0.0

    def roll_rad(self) -> float:
        """True roll angle now (rad)."""
        w = self._d - self.params.actuator.moment_gain_nm_per_m * self.x[self._n + 1]
        return float(self.ss.C[0, :self._n] @ self.x[:self._n] + self.ss.D[0, 0] * w)

    def outputs(self) -> RigOutputs:
        """Sample every output now (draws LVDT noise: call once per published sample)."""
        act = self.params.actuator
        circ = self.params.circuit
        n = self._n
        xa = float(self.x[n + 1])
        wm = float(self.x[n])
        his = act.moment_gain_nm_per_m * xa
        w = self._d - his
        roll = self.roll_rad()
        rate = float(self._rate_row @ self.x[:n] + self._rate_d * w)
        dp = circ.roll_pressure_pa_per_rad * roll + his / circ.moment_per_pressure_m3
        zl, zr = displacements(roll, self.params.lvdt.lever_arm_m)
        lead = act.lead_m_per_rev / (2.0 * math.pi)
        return RigOutputs(
            t_ns=self.t_ns, roll_rad=roll, roll_rate_rad_s=rate, piston_m=xa,
            piston_speed_m_s=lead * wm, motor_angle_rad=xa / lead, motor_speed_rad_s=wm,
            motor_command_rad_s=self._u, his_moment_nm=his, disturbance_nm=self._d,
            p1_pa=circ.precharge_pa + 0.5 * dp, p2_pa=circ.precharge_pa - 0.5 * dp,
            z_left_m=zl, z_right_m=zr,
            lvdt_left_v=self.lvdt_left.sample(zl), lvdt_right_v=self.lvdt_right.sample(zr))

    def plant_states(self) -> FloatArray:
        """The plant's states (SI), a copy: observability form, or the half-car's 8 states."""
        return self.x[:self._n].copy()
