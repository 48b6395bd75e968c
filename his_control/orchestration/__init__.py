"""Orchestration: running the package's nodes as a graph of processes (the graph description,
process start and stop, the operator that drives a running graph, the main job). Not nodes
themselves; only the operator and the main job talk ROS."""
