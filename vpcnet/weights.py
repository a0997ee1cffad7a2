"""Shipped and trained weights: saving (fp16 storage), loading (``torch.load(weights_only=True)``).

A weights file holds ``{"model": state_dict, "model_config": json, "name": str}``; beside it a JSON
of the same stem records the training command, steps and test metrics. The default weights are the
cpu-preset VPC-Net shipped in ``vpcnet/weights/``.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from kitti_io.errors import DataError
from kitti_io.provenance import file_sha256

from .zoo import build_model, config_from_dict

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_MODEL = "vpcnet"


def shipped_path(model: str = DEFAULT_MODEL, preset: str = "cpu") -> Path:
    return WEIGHTS_DIR / f"{model}_{preset}.pt"


SHIPPED_MODELS = ("vpcnet", "pcn", "stn", "stn_pfe", "topnet", "3depn")


def shipped_weights(preset: str = "cpu") -> list[Path]:
    """The shipped weights files of `SHIPPED_MODELS` at ``preset`` that are present, in that order."""
    return [p for p in (shipped_path(m, preset) for m in SHIPPED_MODELS) if p.is_file()]


def save_weights(model, path: str | Path, name: str, half: bool = True) -> Path:
    """Write the model's weights (floats as fp16 when ``half``; BN counters stay integers)."""
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": state, "model_config": json.dumps(model.config.to_dict()), "name": name}, path)
    return path


def load_model(path: str | Path | None = None, expect=None) -> tuple[object, dict]:
    """A network in eval mode from a weights file or a training checkpoint (default: the shipped VPC-Net).

    Any network of :mod:`vpcnet.zoo` (the configuration in the file says which).

    Returns:
        (model, info) where info has 'path', 'sha256', 'name' and 'model_config'.

    Raises:
        DataError: missing or unreadable file, or (with ``expect``) weights of another configuration.
    """
    path = Path(path) if path is not None else shipped_path()
    if not path.is_file():
        raise DataError(path, "weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        cfg = config_from_dict(json.loads(state["model_config"]))
    except Exception as e:  # torch raises several types for foreign or corrupt files
        raise DataError(path, f"not a vpcnet weights file or checkpoint ({e.__class__.__name__})") from None
    if expect is not None and cfg != expect:
        raise DataError(path, "weights of another model configuration or preset")
    model = build_model(cfg)
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    model.eval()
    name = state.get("name") or path.stem
    return model, {"path": str(path), "sha256": file_sha256(path), "name": name, "model_config": cfg.to_dict()}
