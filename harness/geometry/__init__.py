"""Geometry that both the completion and the protocols stand on: the one yaw-constrained ICP
(:mod:`harness.geometry.yaw_icp`), used by the registration solvers and by every fit of a completion to its
points.
"""
