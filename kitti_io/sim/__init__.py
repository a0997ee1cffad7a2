"""Simulation: procedural vehicles, scanners, simulated drives."""
