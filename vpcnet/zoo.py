"""Every completion network of the project by name: its configuration at a preset, construction, and the
configuration read back from a weights file.

  name       network                                  module
  vpcnet     VPC-Net (STN + PFE + refiner)            :mod:`vpcnet.model`
  pcn        PCN (VPC-Net with all three off)         :mod:`vpcnet.model`
  stn        ablation: STN only                       :mod:`vpcnet.model`
  stn_pfe    ablation: STN + PFE                      :mod:`vpcnet.model`
  topnet     TopNet, tree-structured decoder          :mod:`vpcnet.topnet`
  3depn      3D-EPN, volumetric encoder-predictor     :mod:`vpcnet.epn3d`

Every network takes (B, N, 3) canonical-frame partials with a (B, N) mask and returns a
:class:`vpcnet.model.CompletionOutput` from ``forward`` (training) and ``infer`` (eval mode), and its own
training loss from ``loss(output, gt, gt_coarse, weight, emd)``; so `vpcnet.train`, `vpcnet.evaluate`,
`vpcnet.complete` and the harness treat them alike. Presets: 'paper' (the published sizes) and 'cpu'
(sized for this project's 2-core machine, 1024 output points for every network).
"""
from __future__ import annotations

import dataclasses
from typing import Mapping

from .epn3d import EPN3D, EPN_PRESETS, EPNConfig
from .model import MODEL_FLAGS, PRESETS, ModelConfig, VPCNet
from .topnet import TOPNET_PRESETS, TopNet, TopNetConfig

__all__ = ["model_names", "preset_names", "config_for", "build_model", "config_from_dict", "name_of"]

_OTHERS = {"topnet": (TopNetConfig, TOPNET_PRESETS, TopNet), "3depn": (EPNConfig, EPN_PRESETS, EPN3D)}
model_names: tuple[str, ...] = (*MODEL_FLAGS, *_OTHERS)
preset_names: tuple[str, ...] = tuple(PRESETS)


def config_for(model_name: str, preset: str = "paper", **overrides):
    """The configuration of network ``model_name`` (one of `model_names`) at ``preset`` ('paper' or
    'cpu'); ``overrides`` replace further fields.

    Raises:
        ValueError: unknown model or preset.
    """
    if model_name not in model_names:
        raise ValueError(f"unknown model {model_name!r}; choose one of {', '.join(model_names)}")
    if preset not in preset_names:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(preset_names)}")
    if model_name in MODEL_FLAGS:
        return dataclasses.replace(PRESETS[preset], **MODEL_FLAGS[model_name], **overrides)
    _, presets, _ = _OTHERS[model_name]
    return dataclasses.replace(presets[preset], **overrides)


def build_model(config):
    """A freshly initialised network for ``config`` (training mode, float32, CPU)."""
    if isinstance(config, ModelConfig):
        return VPCNet(config)
    for cls, _, net in _OTHERS.values():
        if isinstance(config, cls):
            return net(config)
    raise TypeError(f"not a network configuration: {type(config).__name__}")


def config_from_dict(d: Mapping):
    """The configuration saved as ``config.to_dict()``; dicts without 'arch' are VPC-Net's (older files).

    Raises:
        ValueError: an unknown 'arch' or fields the configuration does not have.
    """
    arch = d.get("arch", "vpcnet")
    if arch == "vpcnet":
        return ModelConfig.from_dict({k: v for k, v in d.items() if k != "arch"})
    for cls, _, _ in _OTHERS.values():
        if cls.arch == arch:
            return cls.from_dict(d)
    raise ValueError(f"unknown network architecture {arch!r}")


def name_of(config) -> str:
    """The model name of a configuration: 'vpcnet', 'pcn', 'stn', 'stn_pfe', 'topnet' or '3depn'
    ('unknown' for a VPC-Net flag combination that is none of the four)."""
    if isinstance(config, ModelConfig):
        return next((m for m, fl in MODEL_FLAGS.items() if all(getattr(config, k) == v for k, v in fl.items())),
                    "unknown")
    for name, (cls, _, _) in _OTHERS.items():
        if isinstance(config, cls):
            return name
    raise TypeError(f"not a network configuration: {type(config).__name__}")
