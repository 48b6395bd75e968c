#!/usr/bin/env python3
"""The main job in hardware mode on simulated devices, with a simulated operator.

Starts ``sim_rig`` simulating the rig's devices (IIO folder, CiA 402 drive on a CAN hub on
127.0.0.1, lock step) on a claimed domain, a simulated operator that follows the job's
requests (:class:`his_control.orchestration.sim_operator.SimulatedOperator`), then

    his_experiment --rig hardware --sim-time --yes --params-file <the devices' file> ...

with the arguments given after ``--`` (default: the whole job). Everything it writes goes to
``--out`` (the run folder) and ``<out>_devices/`` (the devices and their logs).

    .venv/bin/python tools/hardware_run_on_simulated_devices.py --out hw_run
    .venv/bin/python tools/hardware_run_on_simulated_devices.py --out hw_run -- --stages drops
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from pathlib import Path

from his_control.orchestration.sim_operator import simulated_rig


def main(argv: list[str] | None = None) -> int:
    """Run the job; its exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if '--' in argv:
        extra = argv[argv.index('--') + 1:]
        argv = argv[:argv.index('--')]
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, required=True, help='the run folder (new)')
    parser.add_argument('--speed', type=float, default=4.0,
                        help='the simulated rig at most this times real time (default 4)')
    args = parser.parse_args(argv)
    devices = args.out.with_name(args.out.name + '_devices')
    if args.out.exists() or devices.exists():
        parser.error(f'{args.out} or {devices} exists: name a new run folder')
    devices.mkdir(parents=True)
    exe = Path(sys.executable).parent / 'his_experiment'
    with simulated_rig(devices, args.speed) as (domain, params, operator):
        cmd = [str(exe), '--rig', 'hardware', '--sim-time', '--yes', '--params-file',
               str(params), '--domain', str(domain), '--out', str(args.out), *extra]
        print('[hardware_run] ' + ' '.join(cmd), flush=True)
        job = subprocess.Popen(cmd, env={**os.environ, 'HIS_CONTROL_DOMAIN_HELD': str(domain)})
        try:
            code = job.wait()
        except KeyboardInterrupt:
            # Ctrl-C: the job makes the rig safe and stops its nodes; wait for it (a kill
            # would leave its nodes running).
            job.send_signal(signal.SIGINT)
            code = job.wait()
        print(f'[hardware_run] the simulated operator did: '
              f'{", ".join(f"{r} ({s})" for r, s in operator.done)}', flush=True)
    return code


if __name__ == '__main__':
    sys.exit(main())
