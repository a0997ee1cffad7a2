"""Shipped and trained weights: saving (fp16 storage), loading (``torch.load(weights_only=True)``).

A weights file holds ``{"model": state_dict, "model_config": json, "name": str}``; beside it a JSON
of the same stem records the training command, steps and test metrics. The default weights are the
cpu-preset VPC-Net shipped in ``vpcnet/weights/``.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from kitti_io.atomic import atomic_open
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
    """Write the model's weights (floats as fp16 when ``half``; BN counters stay integers), atomically."""
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        torch.save({"model": state, "model_config": json.dumps(model.config.to_dict()), "name": name}, f)
    return path


def check_finite(tensors: dict, path) -> None:
    """Refuse a state dict with a NaN or inf in any floating tensor (diverged or damaged weights).

    Raises:
        DataError: naming ``path`` and the first such tensor.
    """
    for k, v in tensors.items():
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all()):
            bad = int((~torch.isfinite(v)).sum())
            raise DataError(path, f"tensor '{k}' holds {bad} NaN or inf value(s) of {v.numel()} "
                                  "(diverged or damaged weights)")


def load_state(model, tensors: dict, path) -> None:
    """``model.load_state_dict(tensors)`` (floats cast to the model's dtype), with a file that does not fit
    its own configuration refused in one line instead of torch's multi-line RuntimeError.

    Raises:
        DataError: naming ``path`` and the first missing, unexpected or mis-shaped tensor.
    """
    want = model.state_dict()
    for k, v in want.items():
        if k not in tensors:
            raise DataError(path, f"tensor '{k}' of its model_config is missing (tensors and config disagree)")
        if not isinstance(tensors[k], torch.Tensor) or tuple(tensors[k].shape) != tuple(v.shape):
            have = tuple(tensors[k].shape) if isinstance(tensors[k], torch.Tensor) else type(tensors[k]).__name__
            raise DataError(path, f"tensor '{k}' has shape {have}, its model_config needs "
                                  f"{tuple(v.shape)} (tensors and config disagree)")
    extra = next((k for k in tensors if k not in want), None)
    if extra is not None:
        raise DataError(path, f"tensor '{extra}' is not in its model_config (tensors and config disagree)")
    model.load_state_dict({k: v.to(want[k].dtype) if v.is_floating_point() else v for k, v in tensors.items()})


def load_model(path: str | Path | None = None, expect=None) -> tuple[object, dict]:
    """A network in eval mode from a weights file or a training checkpoint (default: the shipped VPC-Net).

    Any network of :mod:`vpcnet.zoo` (the configuration in the file says which).

    Returns:
        (model, info) where info has 'path', 'sha256', 'name' and 'model_config'.

    The model's ``source`` attribute is set to the path, so that :mod:`vpcnet.complete` can name the file
    when a completion is not finite.

    Raises:
        DataError: missing or unreadable file, a NaN or inf in any tensor (:func:`check_finite`), tensors
            that do not fit the file's own configuration (:func:`load_state`), or (with ``expect``)
            weights of another configuration.
    """
    path = Path(path) if path is not None else shipped_path()
    if not path.is_file():
        raise DataError(path, "weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        cfg = config_from_dict(json.loads(state["model_config"]))
        tensors = dict(state.get("ema_model") or state["model"])  # a checkpoint's EMA weights when it has them
    except Exception as e:  # torch raises several types for foreign or corrupt files
        raise DataError(path, f"not a vpcnet weights file or checkpoint ({e.__class__.__name__})") from None
    if expect is not None and cfg != expect:
        raise DataError(path, "weights of another model configuration or preset")
    check_finite(tensors, path)
    model = build_model(cfg)
    load_state(model, tensors, path)
    model.eval()
    model.source = str(path)
    name = state.get("name") or path.stem
    return model, {"path": str(path), "sha256": file_sha256(path), "name": name, "model_config": cfg.to_dict()}
