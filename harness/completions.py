"""Completing crops once, batched, with an on-disk cache.

A :class:`Completer` turns crops ``(points (N, >=3) velodyne frame, box)`` into completions
``(M, 3)`` in the same velodyne frame: :class:`NetworkCompleter` runs a VPC-Net / PCN model
(:func:`vpcnet.complete.complete_crops`: canonicalise by the box, complete, map back with the box),
:class:`TemplateCompleter` places the fixed template car in the box (:mod:`harness.template`).

:func:`complete_cached` keeps each completion as ``<cache_dir>/<key>.npy`` (float64, velodyne frame),
where the key hashes the crop's xyz (float32 bytes), the box it is completed in (7 numbers), the box
source's tag and the completer's fingerprint (the weights' sha256, or the template's), so a re-run, or
another run that shares the folder, completes only what it has not seen.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from kitti_io.boxes import Box
from kitti_io.errors import DataError
from kitti_io.progress import progress as progress_bar

__all__ = ["Completer", "NetworkCompleter", "TemplateCompleter", "model_fingerprint", "completion_key",
           "complete_cached", "make_completer", "completer_for", "completers_for", "check_config",
           "COMPLETION_MODELS"]

def _completion_models() -> tuple[str, ...]:
    from vpcnet.zoo import model_names

    return (*model_names, "template")


# Every network of vpcnet.zoo (shipped cpu weights: vpcnet, pcn, topnet, 3depn), and a fixed template car.
COMPLETION_MODELS = _completion_models()


class Completer:
    """Interface: ``fingerprint`` (hex str), ``name`` and ``complete(crops) -> list[(M, 3)]``."""

    name: str
    fingerprint: str
    info: dict

    def complete(self, crops: Sequence[tuple[np.ndarray, Box]]) -> list[np.ndarray]:  # pragma: no cover
        raise NotImplementedError


def model_fingerprint(model) -> str:
    """sha256 of a model's configuration and parameters (for models that did not come from a file)."""
    import json

    h = hashlib.sha256(json.dumps(model.config.to_dict(), sort_keys=True).encode())
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


class NetworkCompleter(Completer):
    """A completion network (eval mode), run in batches of ``batch`` crops."""

    def __init__(self, model, info: dict | None = None, batch: int = 32):
        self.model = model.eval()
        self.batch = int(batch)
        info = dict(info or {})
        info.setdefault("sha256", model_fingerprint(model))
        info.setdefault("name", "in-memory model")
        info.setdefault("path", None)
        info.setdefault("model_config", model.config.to_dict())
        self.info = info
        self.name = str(info["name"])
        self.fingerprint = str(info["sha256"])

    def complete(self, crops):
        from vpcnet.complete import complete_crops

        return complete_crops(self.model, list(crops), batch=self.batch)


class TemplateCompleter(Completer):
    """The fixed template car (:mod:`harness.template`) stretched into each box."""

    def __init__(self, n_points: int = 1024, cache_dir: str | Path | None = None):
        from .template import TEMPLATE_VEHICLES, template_fingerprint

        self.n_points = int(n_points)
        self.cache_dir = cache_dir
        self._template: np.ndarray | None = None
        self.fingerprint = template_fingerprint(n_points)
        self.name = "template"
        self.info = {"name": "template", "sha256": self.fingerprint, "path": None, "n_points": int(n_points),
                     "vehicles": [list(v) for v in TEMPLATE_VEHICLES]}

    @property
    def template(self) -> np.ndarray:
        """(n_points, 3) the template (made, or read from ``cache_dir``, on first use)."""
        if self._template is None:
            from .template import template_canonical

            self._template = template_canonical(self.n_points, self.cache_dir)
        return self._template

    def complete(self, crops):
        from .template import place_template

        return [place_template(box, self.template) for _, box in crops]


def make_completer(model_name: str, weights=None, preset: str = "cpu", batch: int = 32,
                   template_points: int = 1024, cache_dir: str | Path | None = None) -> Completer:
    """The completer for ``--model``.

    Args:
        model_name: a network of :mod:`vpcnet.zoo` ('vpcnet', 'pcn', 'topnet', '3depn', ...) or 'template'.
        weights: a :class:`Completer` (returned as it is); for a network, a model object (used as
            given), a weights path, or None (the shipped weights ``vpcnet/weights/<model>_<preset>.pt``).
            Ignored for the template.
        preset: the preset the weights must have ('cpu' or 'paper'); weights of another model or preset
            are refused (:func:`check_config`).

    Raises:
        DataError: unknown model, missing or unreadable weights, weights of another model or preset.
    """
    if model_name not in COMPLETION_MODELS:
        raise DataError(None, f"unknown model '{model_name}'; choose one of {', '.join(COMPLETION_MODELS)}")
    if isinstance(weights, Completer):
        return weights
    if model_name == "template":
        return TemplateCompleter(template_points, cache_dir)
    if weights is not None and not isinstance(weights, (str, os.PathLike)):
        return NetworkCompleter(weights, batch=batch)
    from vpcnet.weights import load_model, shipped_path
    from vpcnet.zoo import preset_names

    if preset not in preset_names:
        raise DataError(None, f"unknown preset '{preset}'; choose one of {', '.join(preset_names)}")
    path = Path(weights) if weights is not None else shipped_path(model_name, preset)
    model, info = load_model(path)
    check_config(model.config, model_name, preset, path)
    return NetworkCompleter(model, info, batch=batch)


def completer_for(config, model=None, cache_dir: str | Path | None = None, *, name: str | None = None) -> Completer:
    """The completer of a run's configuration: :func:`make_completer` with the completion settings every
    harness configuration carries (``model``, ``preset``, ``batch``, ``template_points``).

    Args:
        config: a run configuration (:class:`harness.registration.RegistrationConfig`,
            :class:`harness.completeness.CompletenessConfig`, :class:`harness.shape.ShapeConfig`,
            :class:`harness.pose.PoseConfig`, ...).
        model: as ``weights`` of :func:`make_completer` (a :class:`Completer`, a model object, a weights
            path, or None for the shipped weights).
        cache_dir: where the template car is cached (``model='template'`` only).
        name: the model to make, for the configurations that name several (``config.models``); default
            ``config.model``.

    Raises:
        DataError: as :func:`make_completer`.
    """
    return make_completer(config.model if name is None else name, model, config.preset, config.batch,
                          config.template_points, cache_dir)


def completers_for(config, cache_dir: str | Path | None = None) -> dict[str, Completer]:
    """model -> :func:`completer_for` of each of ``config.models`` (shipped weights), in that order."""
    return {m: completer_for(config, None, cache_dir, name=m) for m in config.models}


def check_config(cfg, model_name: str, preset: str, path=None) -> None:
    """Refuse weights of another network (architecture, or STN / PFE / refiner flags) or another preset
    (layer sizes).

    ``refine_with_input`` may differ (the paper's KITTI setting turns it off); everything else must equal
    :func:`vpcnet.zoo.config_for` ``(model_name, preset)``.
    """
    import dataclasses

    from vpcnet.zoo import config_for, name_of, preset_names

    have = name_of(cfg)
    if have != model_name:
        raise DataError(path, f"weights of another model ({have}), not {model_name}")
    skip = {"refine_with_input", "num_output"}

    def differs(p: str) -> list[str]:
        want = config_for(model_name, p)
        return [f.name for f in dataclasses.fields(cfg) if f.name not in skip and getattr(cfg, f.name) != getattr(want, f.name)]

    diff = differs(preset)
    if diff:
        other = next((p for p in preset_names if p != preset and not differs(p)), None)
        what = f"preset '{other}'" if other else "another preset"
        raise DataError(path, f"weights of {what}, not '{preset}' (they differ in {', '.join(diff)})")


def completion_key(points: np.ndarray, box: Box, fingerprint: str, box_tag: str) -> str:
    """Cache key (hex, 40 characters) of one completion."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(box.as_array(), dtype=np.float64).tobytes())
    h.update(fingerprint.encode())
    h.update(box_tag.encode())
    return h.hexdigest()[:40]


def complete_cached(completer: Completer, crops: Sequence[tuple[np.ndarray, Box]], cache_dir: str | Path,
                    box_tag: str = "gt", chunk: int = 64, progress: bool | None = None) -> list[np.ndarray]:
    """Completions of ``crops`` (each (N_i >= 1, >=3) velodyne frame with its box), from the cache when there.

    Missing ones are completed in chunks of ``chunk`` crops (the network batches inside a chunk) and
    written as they finish, so an interrupted run keeps what it completed.

    Returns:
        One (M, 3) float64 array per crop, velodyne frame, in the input order.
    """
    from .run_folder import save_npy

    cache = Path(cache_dir)
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(cache, f"cannot create the completion cache ({e.strerror})") from None
    keys = [completion_key(p, b, completer.fingerprint, box_tag) for p, b in crops]
    out: list[np.ndarray | None] = [None] * len(crops)
    todo = []
    for i, k in enumerate(keys):
        path = cache / f"{k}.npy"
        if path.is_file():
            try:
                out[i] = np.load(path)
                continue
            except (OSError, ValueError):
                pass  # a damaged file is redone
        todo.append(i)
    bar = progress_bar(total=len(todo), desc=f"complete ({completer.name})", unit="crop",
                       progress=progress if todo else False)
    for lo in range(0, len(todo), chunk):
        idx = todo[lo:lo + chunk]
        done = completer.complete([crops[i] for i in idx])
        for i, c in zip(idx, done):
            save_npy(cache / f"{keys[i]}.npy", np.asarray(c, dtype=np.float64))
            out[i] = np.asarray(c, dtype=np.float64)
        bar.update(len(idx))
    bar.close()
    return out  # type: ignore[return-value]
