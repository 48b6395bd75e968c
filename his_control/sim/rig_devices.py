"""The rig's devices, simulated beneath the hardware drivers: the physics talks to them, the
drivers talk to them, and nothing in between is a ROS topic.

- the motor drive: a simulated CiA 402 drive (:mod:`.cia402_drive`) on a CAN bus on
  127.0.0.1 (:mod:`.can_hub`, python-can's ``socketcand`` interface): the drive's target
  velocity is the rig's motor command, the rig's motor angle and speed its feedback;
- the sensors and the roll actuator: a simulated IIO device folder (:mod:`.iio_device`,
  laid out by :func:`~.iio_device.rig_device`): the LVDT voltages, the circuit pressures and
  the load cell are written to its ADC inputs every sample, the roll actuator's command is
  read from its DAC output.

Pure: no ROS. ``sim_rig`` with ``devices.enabled`` builds one of these and calls
:meth:`RigDevices.command` before each sample and :meth:`RigDevices.write` after it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from his_control.core.errors import ConfigError
from his_control.core.params import Params, param
from his_control.sim.iio_device import (LOAD_CELL, LVDT_LEFT, LVDT_RIGHT, PRESSURE_1,
                                        PRESSURE_2, ROLL_ACTUATOR, SimIioDevice, rig_device)


@dataclass(frozen=True)
class RigDeviceParams(Params):
    """The simulated devices of ``sim_rig`` (``devices.*``); their calibrations match the
    drivers' config files (motor_drive.yaml, lvdt_driver.yaml)."""

    enabled: bool = param(False, 'simulate the devices beneath the hardware drivers (CAN '
                          'drive, IIO folder) instead of publishing the sensor and actuator '
                          'topics and taking actuator/speed_cmd', read_only=True)
    iio_dir: str = param('', 'folder of the simulated IIO device (created; the drivers read '
                         '<iio_dir>/iio:device0)', read_only=True)
    can_host: str = param('127.0.0.1', 'CAN hub address (socketcand protocol; loopback)',
                          read_only=True)
    can_port: int = param(0, 'CAN hub TCP port (0 with start_hub: a free one, reported on '
                          '/diagnostics as can_port)', lo=0, hi=65535, read_only=True)
    can_channel: str = param('can0', 'CAN channel name on the hub', read_only=True)
    start_hub: bool = param(True, 'run the CAN hub in this process (false: join a running '
                            'one)', read_only=True)
    node_id: int = param(1, 'CANopen node id of the simulated drive', lo=1, hi=127,
                         read_only=True)
    counts_per_rev: float = param(4096.0, 'encoder counts per motor revolution (as the drive '
                                  'reports position)', lo=1.0, hi=1e9, read_only=True)
    velocity_units_per_rad_s: float = param(0.0, 'the drive\'s velocity unit per rad/s (0: '
                                            'counts/s)', lo=0.0, hi=1e9, read_only=True)
    pressure_pa_per_v: float = param(1.0e5, 'pressure transducers: Pa per volt (0-10 V for '
                                     '0-1 MPa)', lo=1.0, hi=1e9, read_only=True)
    load_cell_nm_per_v: float = param(100.0, 'load cell on the roll actuator: N*m per volt',
                                      lo=1e-3, hi=1e6, read_only=True)
    roll_actuator_nm_per_v: float = param(100.0, 'roll actuator command: N*m per volt of '
                                          'its DAC output', lo=1e-3, hi=1e6, read_only=True)

    def check(self) -> None:
        if self.enabled:
            if not self.iio_dir:
                raise ConfigError('devices.iio_dir: a folder is needed when devices.enabled')
            if self.can_port == 0 and not self.start_hub:
                raise ConfigError('devices.can_port: the port of the running CAN hub is '
                                  'needed when start_hub is false')

    @property
    def device_dir(self) -> Path:
        """The IIO device folder the drivers read (``iio.device_dir``)."""
        return Path(self.iio_dir) / 'iio:device0'


#: Faults of the simulated drive that ``device_faults.drive`` injects (see
#: :meth:`his_control.sim.cia402_drive.SimulatedCia402Drive.inject`).
DRIVE_FAULTS = ('none', 'mute', 'heartbeat_stop', 'pdo_stop', 'fault')


@dataclass(frozen=True)
class DeviceFaultParams(Params):
    """Faults injected into the simulated devices while running (``device_faults.*``)."""

    drive: str = param('none', 'the simulated drive: mute (off the bus: neither sends nor '
                       'hears), heartbeat_stop, pdo_stop (no feedback PDOs), fault (a drive '
                       'fault with its EMCY); none clears', choices=DRIVE_FAULTS)
    drive_error_code: int = param(0x2310, 'fault: the EMCY error code (0x2310: continuous '
                                  'over-current)', lo=0x1000, hi=0xFFFF)


class RigDevices:
    """The simulated drive on its CAN bus, and the IIO folder (see the module doc)."""

    def __init__(self, params: RigDeviceParams) -> None:
        import can

        from his_control.sim.can_hub import CanHub
        from his_control.sim.cia402_drive import SimulatedCia402Drive
        params.check()
        self.params = params
        self.iio: SimIioDevice = rig_device(params.iio_dir)
        self.hub: CanHub | None = None
        self.port = params.can_port
        if params.start_hub:
            self.hub = CanHub(port=params.can_port, host=params.can_host).start()
            self.port = self.hub.port
        from his_control.io.canopen_drive import quiet_socketcand_client
        quiet_socketcand_client()
        try:
            bus = can.Bus(interface='socketcand', host=params.can_host, port=self.port,
                          channel=params.can_channel)
        except Exception as exc:
            self.close()
            raise ConfigError(f'devices: CAN hub {params.can_host}:{self.port} not '
                              f'reachable: {exc}') from exc
        vel = params.velocity_units_per_rad_s or None
        self.drive = SimulatedCia402Drive(bus, params.node_id,
                                          counts_per_rev=params.counts_per_rev,
                                          velocity_units_per_rad_s=vel).start()
        self._absent: dict[int, str] = {}     # ADC channel -> the fault standing for it
        self._dac_volts = 0.0                 # the roll actuator DAC's last output

    def commands_received(self) -> int:
        """RPDOs the drive took in so far: a new one is a new command (the lock step)."""
        return self.drive.rpdo_count

    def command(self) -> float:
        """The motor speed the drive is told to run at (rad/s; 0 unless enabled)."""
        return self.drive.commanded_speed_rad_s()

    def roll_actuator_nm(self) -> float:
        """The roll actuator's commanded moment (N*m) from its DAC output. A read that finds
        no value (the file caught between a writer's truncate and write: sysfs is atomic, the
        simulated folder is not) keeps the last value, as the DAC's output holds."""
        volts = self.iio.output_volts(ROLL_ACTUATOR)
        if volts is not None:
            self._dac_volts = volts
        return self._dac_volts * self.params.roll_actuator_nm_per_v

    def write(self, t_ns: int, motor_angle_rad: float, motor_speed_rad_s: float,
              lvdt_left_v: float | None, lvdt_right_v: float | None, p1_pa: float,
              p2_pa: float, actuator_moment_nm: float) -> None:
        """One sample out to the devices: the drive's feedback (sent at once), the ADC inputs.

        An LVDT that dropped out (None) reads as a missing channel file, a non-finite voltage
        (the simulated sensor's NaN fault) as an unreadable value; a finite one saturates at
        the ADC's range as a real converter does."""
        self.drive.set_feedback(motor_angle_rad, motor_speed_rad_s)
        self.drive.publish(t_ns)
        self._input(LVDT_LEFT, lvdt_left_v)
        self._input(LVDT_RIGHT, lvdt_right_v)
        p = self.params
        self._input(PRESSURE_1, p1_pa / p.pressure_pa_per_v)
        self._input(PRESSURE_2, p2_pa / p.pressure_pa_per_v)
        self._input(LOAD_CELL, actuator_moment_nm / p.load_cell_nm_per_v)

    def _input(self, k: int, volts: float | None) -> None:
        path = self.iio.input_file(k)
        want = 'missing' if volts is None else 'garbage' if math.isnan(volts) else None
        if want != self._absent.get(k):
            if k in self._absent:
                self.iio.heal(path)
                del self._absent[k]
            if want is not None:
                self.iio.inject(path, want)
                self._absent[k] = want
        if volts is not None and not math.isnan(volts):
            self.iio.set_input_volts(k, volts)

    def set_faults(self, faults: DeviceFaultParams) -> None:
        """Inject the drive fault ``faults.drive`` (clearing any other first), or clear."""
        self.drive.clear()
        if faults.drive != 'none':
            self.drive.inject(faults.drive, faults.drive_error_code)

    def close(self) -> None:
        """Stop the drive and the hub; safe twice."""
        drive = getattr(self, 'drive', None)
        if drive is not None:
            drive.stop()
        if self.hub is not None:
            self.hub.stop()
            self.hub = None
