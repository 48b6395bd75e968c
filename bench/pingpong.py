#!/usr/bin/env python3
"""The bare rclpy baseline of the control loop: the same message types over the same hops.

Five roles, each its own process (``bench_loop.py`` starts them), doing nothing but relay:

- ``source`` (as sim_rig): a wall timer at ``--rate`` publishes ``lvdt/left/raw`` and
  ``lvdt/right/raw`` (Vector3Stamped, sensor QoS, stamped now); subscribes the command;
- ``left`` / ``right`` (as the drivers): raw -> ``lvdt/<side>/displacement`` (PointStamped);
- ``join`` (as the estimator): a left and a right sample of one stamp -> ``roll/estimate``
  (JointState, reliable);
- ``ctrl`` (as the controller): estimate -> ``actuator/speed_cmd`` (JointState, stamped now)
  and ``actuator/speed_cmd/source`` (TimeReference, time_ref = the samples' stamp).
"""
from __future__ import annotations

import argparse

import rclpy
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import Header

from his_control.ros.msgs import SENSOR_QOS, STATE_QOS
from his_control.ros.runner import EXECUTORS, spin_nodes


def source(node: Node, rate: float) -> None:
    pubs = [node.create_publisher(Vector3Stamped, f'lvdt/{s}/raw', SENSOR_QOS)
            for s in ('left', 'right')]

    def tick() -> None:
        stamp = node.get_clock().now().to_msg()
        for pub in pubs:
            msg = Vector3Stamped()
            msg.header.stamp = stamp
            msg.vector.x = 0.0
            pub.publish(msg)
    node.create_timer(1.0 / rate, tick)
    node.create_subscription(JointState, 'actuator/speed_cmd', lambda _msg: None, STATE_QOS)


def relay(node: Node, side: str) -> None:
    pub = node.create_publisher(PointStamped, f'lvdt/{side}/displacement', SENSOR_QOS)

    def on_raw(msg: Vector3Stamped) -> None:
        out = PointStamped()
        out.header.stamp = msg.header.stamp
        out.point.z = msg.vector.x
        pub.publish(out)
    node.create_subscription(Vector3Stamped, f'lvdt/{side}/raw', on_raw, SENSOR_QOS)


def join(node: Node) -> None:
    pub = node.create_publisher(JointState, 'roll/estimate', STATE_QOS)
    waiting: dict[str, tuple[int, int]] = {}

    def on_side(side: str, msg: PointStamped) -> None:
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        other = 'right' if side == 'left' else 'left'
        if waiting.get(other) == key:
            del waiting[other]
            out = JointState()
            out.header.stamp = msg.header.stamp
            out.name = ['roll', 'estimate_valid', 'x1', 'x2', 'd']
            out.position = [0.0, 1.0, 0.0, 0.0, 0.0]
            pub.publish(out)
        else:
            waiting[side] = key
    for side in ('left', 'right'):
        node.create_subscription(PointStamped, f'lvdt/{side}/displacement',
                                 lambda msg, side=side: on_side(side, msg), SENSOR_QOS)


def ctrl(node: Node) -> None:
    pub = node.create_publisher(JointState, 'actuator/speed_cmd', STATE_QOS)
    pub_source = node.create_publisher(TimeReference, 'actuator/speed_cmd/source', STATE_QOS)

    def on_estimate(msg: JointState) -> None:
        now = node.get_clock().now().to_msg()
        out = JointState()
        out.header.stamp = now
        out.name = ['his_motor']
        out.velocity = [0.0]
        pub.publish(out)
        pub_source.publish(TimeReference(header=Header(stamp=now), time_ref=msg.header.stamp,
                                         source='roll/estimate'))
    node.create_subscription(JointState, 'roll/estimate', on_estimate, STATE_QOS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('role', choices=('source', 'left', 'right', 'join', 'ctrl'))
    parser.add_argument('--rate', type=float, default=200.0)
    parser.add_argument('--executor', choices=EXECUTORS, default='single')
    opts = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node(f'pingpong_{opts.role}')
    if opts.role == 'source':
        source(node, opts.rate)
    elif opts.role in ('left', 'right'):
        relay(node, opts.role)
    elif opts.role == 'join':
        join(node)
    else:
        ctrl(node)
    try:
        spin_nodes([node], opts.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
