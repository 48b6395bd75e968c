"""``control_loop``: the loop's nodes composed in one process, spun by one executor.

The same node classes as the separate executables (``sim_rig``, ``lvdt_left``/``lvdt_right``
from ``lvdt_driver``, ``roll_estimator``, ``lqr_controller``), each with its own name,
parameter file from config/ and parameters, sharing one context (one DDS participant) and one
executor. Messages between them still go through the middleware, but within one process::

    control_loop                                # all five, on the default executor
    control_loop --nodes lvdt_left,lvdt_right,roll_estimator,lqr_controller   # the real rig
    control_loop --ros-args -p executor:=single --params-file my_overrides.yaml

``--ros-args`` apply to every node (after its config file, so a node-keyed YAML file there
overrides it). ``bench/bench_loop.py`` compares this with the separate processes.
"""
from __future__ import annotations

import argparse
import sys
from functools import partial
from typing import Callable

from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from his_control.orchestration.description import LOOP, param_text
from his_control.orchestration.description import NODES as GRAPH_NODES
from his_control.resources import config_path
from his_control.ros.lqr_controller import LqrControllerNode
from his_control.ros.lvdt_driver import LvdtDriverNode
from his_control.ros.roll_estimator import RollEstimatorNode
from his_control.ros.runner import DEFAULT_EXECUTOR, EXECUTORS, run_nodes
from his_control.ros.sim_rig import SimRigNode

_CLASSES: dict[str, Callable[..., Node]] = {
    'sim_rig': SimRigNode, 'lvdt_left': LvdtDriverNode, 'lvdt_right': LvdtDriverNode,
    'roll_estimator': RollEstimatorNode, 'lqr_controller': LqrControllerNode}
#: node name -> (class, its config file), in the graph description's order; the drivers are
#: renamed from ``lvdt_driver``.
NODES: dict[str, tuple[Callable[..., Node], str]] = {
    name: (_CLASSES[name], str(GRAPH_NODES[name].config)) for name in LOOP}


def user_ros_args(argv: list[str]) -> list[str]:
    """The ``--ros-args`` part of ``argv`` (without the flag; up to a ``--``)."""
    out: list[str] = []
    inside = False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
        elif arg == '--' and inside:
            inside = False
        elif inside:
            out.append(arg)
    return out


def factories(names: list[str], ros_args: list[str]) -> list[Callable[[], Node]]:
    """One constructor per node: its config file, its name, then the user's arguments."""
    out: list[Callable[[], Node]] = []
    for name in names:
        cls, yaml_name = NODES[name]
        fixed = [arg for key, value in GRAPH_NODES[name].params.items()
                 for arg in ('-p', f'{key}:={param_text(value)}')]
        cli = ['--ros-args', '--params-file', str(config_path(yaml_name)),
               '-r', f'__node:={name}', *fixed, *ros_args]
        out.append(partial(cls, cli_args=cli, use_global_arguments=False))
    return out


def parse(argv: list[str]) -> argparse.Namespace:
    """The options before ``--ros-args``; an unknown node or executor is refused."""
    parser = argparse.ArgumentParser(prog='control_loop', description=__doc__.split('\n')[0])
    parser.add_argument('--nodes', default=','.join(NODES),
                        help=f'comma-separated, of: {", ".join(NODES)} (default all)')
    parser.add_argument('--executor', choices=EXECUTORS,
                        help='default: the nodes\' executor parameter '
                        f'(default {DEFAULT_EXECUTOR})')
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    names = [n.strip() for n in opts.nodes.split(',') if n.strip()]
    unknown = [n for n in names if n not in NODES]
    if unknown or not names:
        parser.error(f'--nodes: unknown {", ".join(unknown)}' if unknown else
                     '--nodes: give at least one node')
    if len(set(names)) != len(names):
        parser.error('--nodes: a node is named twice')
    opts.names = names
    return opts


def main(args: list[str] | None = None) -> None:
    """Run the composed loop until Ctrl-C or shutdown."""
    argv = list(sys.argv if args is None else args)
    opts = parse(argv)
    run_nodes('control_loop', factories(opts.names, user_ros_args(argv)), argv,
              executor=opts.executor)
