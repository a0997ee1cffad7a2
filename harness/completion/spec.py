"""The completion settings every protocol's configuration shares, and their one set of defaults.

``model`` (a name of :data:`harness.completion.completer.COMPLETION_MODELS`, ``NAME@WEIGHTS``, ``files:DIR``, a plugin,
any of them with ``+fit`` or ``+align``), ``preset`` (the preset the weights must have), ``batch`` (crops per network
forward pass) and ``template_points`` (points of the template car). The configurations (registration,
completeness, shape, pose, follow, robustness) keep these as fields of their own, so their manifests are unchanged,
and take the defaults from :data:`COMPLETION`; so does the command line. Light on purpose: no network code.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CompletionSpec", "COMPLETION"]


@dataclass(frozen=True)
class CompletionSpec:
    """What a completion is made with; see the module docstring."""

    model: str = "vpcnet"
    preset: str = "cpu"
    batch: int = 32
    template_points: int = 1024


COMPLETION = CompletionSpec()
