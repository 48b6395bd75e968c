"""Orchestration: running the package's nodes as a graph of processes (the graph description,
process start and stop, the operator that drives a running graph, the harness that tests and
benchmarks probe it with, the main job). Not nodes themselves; only the operator, the harness
and the main job talk ROS."""
