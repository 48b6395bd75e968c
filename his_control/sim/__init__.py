"""The simulated devices in one room: everything that stands in for the real rig.

The rig simulator (:mod:`.rig`: roll path, HIS actuator, circuits, drop tests), its
physical half-car plant (:mod:`.half_car`) and the simulated LVDTs (:mod:`.lvdt_sensor`);
the control chain's drop tests on it (:mod:`.drop_test`) and the FVI sweep run on it
(:mod:`.fvi_harness`). A simulated CiA 402 motor drive on a CANopen bus
(:mod:`.cia402_drive`) and a CAN bus on 127.0.0.1 for separate processes, a socketcand-protocol
hub (:mod:`.can_hub`), stand in for the rig's servo drive and its CAN link.
Pure like the core: never imports rclpy nor :mod:`his_control.ros`; the core never imports
this package (the node ``sim_rig`` in :mod:`his_control.ros` wraps it).
"""
