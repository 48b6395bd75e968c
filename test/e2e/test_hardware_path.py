"""The closed loop through the hardware drivers, as separate processes, on simulated devices.

controller -> ``motor_drive`` -> CAN (socketcand hub on 127.0.0.1) -> simulated CiA 402
drive -> rig physics -> simulated IIO folder -> ``lvdt_driver`` (iio backend) -> estimator ->
controller. ``sim_rig`` runs in devices mode on its own clock in lock step with the drive's
commands (it waits for each command frame), so a loaded machine slows the rig's time rather
than making samples late; every figure is judged in rig time.

The drop tests (step, passive, moderate, aggressive) give the same peaks and settling as the
topic path (the main job's figures: 4.560, 4.003 and 2.602 deg; settling 5.00 s passive).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('canopen')

from rclpy.context import Context  # noqa: E402

from his_control.core.closed_loop import drop_result  # noqa: E402
from his_control.domains import claim_domain  # noqa: E402
from his_control.orchestration.description import (HARDWARE_LOOP, SIM_TIME,  # noqa: E402
                                                   driver_params, free_tcp_port,
                                                   lockstep_rig, rig_devices, start_loop,
                                                   start_node)
from his_control.orchestration.experiment import RUNS, Operator, run_drop  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402

#: The topic path's drop-test peaks (deg), step drops in lock step (the main job's run).
TOPIC_PATH_PEAK_DEG = {'passive': 4.560, 'moderate': 4.003, 'aggressive': 2.602}
#: The difference allowed between the two paths (deg): the LVDTs through a 16-bit ADC, the
#: piston position from the drive's encoder, one more process in the loop.
PEAK_TOLERANCE_DEG = 0.1
#: The rig's pace at most (sim seconds per wall second), in lock step.
RTF = 4.0
SINGLE = {'executor': 'single'}


@pytest.fixture
def hardware_graph(tmp_path: Path) -> Iterator[tuple[Operator, Graph]]:
    """The hardware loop on simulated devices, the controller passive, the drive enabled."""
    port = free_tcp_port()
    iio = tmp_path / 'iio'
    with claim_domain() as claim:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=claim.domain_id)
        op: Operator | None = None
        try:
            with Graph(claim.domain_id, tmp_path / 'logs', env=dict(os.environ)) as graph:
                start_node(graph, 'sim_rig', params={**lockstep_rig(2.0, RTF),
                                                     **rig_devices(iio, port), **SINGLE})
                op = Operator(ctx, graph)
                # The drivers open the devices at start: the rig's IIO folder and CAN hub
                # first (its status says it serves them).
                op.wait('sim_rig serving its devices',
                        lambda: op is not None and op.value('sim_rig: rig', 'can_port') ==
                        str(port), 60.0)
                drivers = driver_params(iio / 'iio:device0', port, lockstep=True)
                start_loop(graph, common={**SIM_TIME, **SINGLE}, names=HARDWARE_LOOP[1:],
                           params={**drivers,
                                   'lqr_controller': {'autostart': True, 'mode': 'passive'}})
                op.wait('the drive enabled and a valid estimate', lambda: _ready(op), 120.0,
                        progress=op.rig_time_ns)
                yield op, graph
        finally:
            if op is not None:
                op.close()
            rclpy.try_shutdown(context=ctx)


def _ready(op: Operator) -> bool:
    return op.value('motor_drive: drive', 'drive_state') == 'operation_enabled' and \
        bool(op.rec.estimate) and op.rec.estimate[-1][2] > 0.5


def test_drop_tests_through_the_hardware_path(hardware_graph: tuple[Operator, Any]) -> None:
    op, graph = hardware_graph
    traces = {label: run_drop(op, label, 'step', ctrl_mode, preset, 8.0)
              for label, ctrl_mode, preset in RUNS}
    # Settling within the passive run's band (2 % of its event), as the main job reports it.
    band = drop_result(traces['passive'], 'step').metrics.band
    results = {label: drop_result(t, 'step', band_abs_deg=band) for label, t in traces.items()}
    print()
    for label, r in results.items():
        m = r.metrics
        print(f'hardware path, step drop, {label}: peak {m.peak:.3f} deg (topic path '
              f'{TOPIC_PATH_PEAK_DEG[label]:.3f}, difference '
              f'{m.peak - TOPIC_PATH_PEAK_DEG[label]:+.3f}), settling {m.settling_time_s} s, '
              f'travel {r.max_travel_m * 1000:.2f} mm, estimate rms '
              f'{r.estimate_rms_error_rad:.2e} rad')
    passive = results['passive'].metrics
    assert passive.settling_time_s is not None and abs(passive.settling_time_s - 5.0) < 0.2
    for label, r in results.items():
        assert abs(r.metrics.peak - TOPIC_PATH_PEAK_DEG[label]) < PEAK_TOLERANCE_DEG, label
    for label in ('moderate', 'aggressive'):
        active = results[label]
        assert active.metrics.settling_time_s is not None
        assert active.metrics.settling_time_s < 0.8 * passive.settling_time_s
        assert active.max_travel_m > 0.0
        assert active.estimate_rms_error_rad < 2e-3
    graph.check_alive()
