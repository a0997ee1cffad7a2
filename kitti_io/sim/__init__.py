"""Simulation: procedural vehicles, scanners, simulated drives, and the simulation cache.

``ensure_sim_drive`` (:mod:`kitti_io.sim.cache`) makes a ``sim_NN`` drive where the readers
(:func:`kitti_io.sequences.open_sequence`) then find it.
"""
from .cache import ensure_sim_drive

__all__ = ["ensure_sim_drive"]
