"""Completing crops once, batched, with an on-disk cache.

A :class:`Completer` turns crops ``(points (N, >=3) velodyne frame, box)`` into completions ``(M, 3)`` in
the same velodyne frame. It wraps one completion method of :mod:`harness.completion.methods` (a network of
:mod:`vpcnet.zoo`, the template car, an outside method's files, a Python plugin), which works in the
canonical frame of each box: the Completer maps each crop there (:func:`kitti_io.canonical.to_canonical`),
calls the method, checks what it returns (one finite (M, 3) array per crop, M >= 1) and maps it back.

:func:`complete_cached` keeps each completion as ``<cache_dir>/<key>.npy`` (float64, velodyne frame),
where the key hashes the crop's xyz (float32 bytes), the box it is completed in (7 numbers), the box
source's tag and the completer's fingerprint (the weights' sha256, the template's, the files' or the
plugin's), so a re-run, or another run that shares the folder, completes only what it has not seen.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from harness.completion.methods import (
    CANON_SUFFIX,
    FILES_PREFIX,
    FIT_SUFFIXES,
    MODEL_SUFFIXES,
    REBOX_SUFFIX,
    CanonMethod,
    FilesMethod,
    FittedMethod,
    FittedTemplateMethod,
    NetworkMethod,
    ReboxMethod,
    TemplateMethod,
    entry_point_names,
    is_plugin_spec,
    method_fingerprint,
    plugin_method,
)
from kitti_io.boxes import Box
from kitti_io.errors import DataError
from kitti_io.progress import progress as progress_bar

__all__ = ["Completer", "model_fingerprint", "completion_key", "complete_cached", "make_completer",
           "completer_for", "completers_for", "check_config", "COMPLETION_MODELS", "is_known_model", "weights_spec",
           "fit_suffix", "canon_spec"]


def _completion_models() -> tuple[str, ...]:
    from vpcnet.zoo import model_names

    return (*model_names, "template", "template_fit")


# Every network of vpcnet.zoo (shipped cpu weights: vpcnet, pcn, topnet, 3depn), a fixed template car and the
# same car fitted to each crop's points (template_fit);
# besides these, --model takes NAME@WEIGHTS, files:DIR and plugins (is_known_model).
COMPLETION_MODELS = _completion_models()
TEMPLATES = ("template", "template_fit")  # completion models without weights


def weights_spec(model: str) -> tuple[str, str] | None:
    """``NAME@WEIGHTS`` (a network of :mod:`vpcnet.zoo` with a weights file of one's own, e.g. a run just
    exported, beside the shipped ``NAME`` in one run) -> (NAME, WEIGHTS); None for any other model string."""
    name, sep, path = model.partition("@")
    if sep and path and name in COMPLETION_MODELS and name not in TEMPLATES:
        return name, path
    return None


def canon_spec(model: str) -> tuple[str, str] | None:
    """``MODEL+canon@WEIGHTS`` (``+canon`` with a box corrector's weights file of one's own) -> (MODEL, WEIGHTS);
    None for any other model string."""
    base, sep, path = model.rpartition(CANON_SUFFIX + "@")
    if sep and base and path:
        return base, path
    return None


def fit_suffix(model: str) -> str | None:
    """The suffix ``model`` ends with (``+fit``, ``+align``, ``+rebox``, ``+canon``:
    :data:`harness.completion.methods.MODEL_SUFFIXES`) after a model name of its own; None when it has none."""
    return next((s for s in MODEL_SUFFIXES if model.endswith(s) and len(model) > len(s)), None)


def is_known_model(model: str) -> bool:
    """True for a name of :data:`COMPLETION_MODELS`, ``NAME@WEIGHTS``, ``files:DIR``, ``package.module:factory``
    or an installed plugin's entry point name (whether it loads is checked when its completer is made)."""
    suffix = fit_suffix(model)
    if suffix:
        return is_known_model(model[:-len(suffix)])
    canon = canon_spec(model)
    if canon:
        return is_known_model(canon[0])
    return model in COMPLETION_MODELS or weights_spec(model) is not None or model.startswith(FILES_PREFIX) \
        or is_plugin_spec(model) or model in entry_point_names()


class Completer:
    """A completion method (:mod:`harness.completion.methods`) applied to crops in the velodyne frame.

    Attributes:
        method: the method (``name``, ``complete(clouds, boxes)`` in the canonical frame).
        name: the method's name; fingerprint: what identifies its results (cache key, manifests);
        info: name, path and sha256 (and whatever else the summaries record of it).
    """

    def __init__(self, method, fingerprint: str, info: dict | None = None, label: str | None = None):
        self.method = method
        self.name = str(getattr(method, "name", label or "method"))
        self.fingerprint = str(fingerprint)
        self.info = {"name": self.name, "sha256": self.fingerprint, "path": None, **(info or {})}
        self.label = label or self.name  # how errors name it (the --model given)

    def complete(self, crops: Sequence[tuple[np.ndarray, Box]]) -> list[np.ndarray]:
        """(M, 3) float64 velodyne-frame completions of ``crops`` (K pairs (points (N_i, >=3), box))."""
        from kitti_io.canonical import from_canonical, to_canonical

        crops = list(crops)
        boxes = [b for _, b in crops]
        try:
            if hasattr(self.method, "complete_crops"):
                done = self.method.complete_crops(crops)
            else:
                done = self.method.complete([to_canonical(p, b) for p, b in crops], boxes)
        except DataError:
            raise
        except Exception as e:  # a plugin's own code: one line naming it
            raise DataError(None, f"--model {self.label}: complete() raised {type(e).__name__}: {e} "
                                  f"(on {len(crops)} crops)") from None
        done = list(done) if done is not None else []
        if len(done) != len(crops):
            raise DataError(None, f"--model {self.label}: complete() returned {len(done)} completions for "
                                  f"{len(crops)} crops")
        out = []
        for k, (q, b) in enumerate(zip(done, boxes)):
            q = np.asarray(q, dtype=np.float64)
            if q.ndim != 2 or q.shape[1] != 3 or len(q) < 1:
                raise DataError(None, f"--model {self.label}: completion {k} has shape {q.shape}; need (M, 3), M >= 1")
            if not np.isfinite(q).all():
                raise DataError(None, f"--model {self.label}: completion {k} holds NaN or inf")
            out.append(from_canonical(q, b))
        return out


def model_fingerprint(model) -> str:
    """sha256 of a model's configuration and parameters (for models that did not come from a file)."""
    import json

    h = hashlib.sha256(json.dumps(model.config.to_dict(), sort_keys=True).encode())
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _network(model, info: dict | None, batch: int) -> Completer:
    info = dict(info or {})
    if "sha256" not in info:  # a model from a file comes with its file's hash
        info["sha256"] = model_fingerprint(model)
    info.setdefault("name", "in-memory model")
    info.setdefault("path", None)
    info.setdefault("model_config", model.config.to_dict())
    method = NetworkMethod(model, info, batch)
    return Completer(method, method.fingerprint, info)


def make_completer(model_name: str, weights=None, preset: str = "cpu", batch: int = 32,
                   template_points: int = 1024, cache_dir: str | Path | None = None) -> Completer:
    """The completer for ``--model``.

    Args:
        model_name: a network of :mod:`vpcnet.zoo` ('vpcnet', 'pcn', 'topnet', '3depn', ...), 'template',
            ``NAME@WEIGHTS`` (network NAME with that weights file, :func:`weights_spec`), ``MODEL+fit`` (any of
            these with its completions fitted to the crop's points, :class:`FittedMethod`; ``+align`` the same
            keeping its heading; ``MODEL+rebox`` completing in the box re-fitted to the points, :class:`ReboxMethod`; ``MODEL+canon`` in the box corrected by the learned box corrector, :class:`CanonMethod`; ``MODEL+canon@WEIGHTS`` the same with a corrector's weights file of one's own, :func:`canon_spec`), ``files:DIR`` (an outside method's completions of exported crops), ``package.module:factory``
            or an installed plugin's name (:mod:`harness.completion.methods`).
        weights: a :class:`Completer` (returned as it is); for a network, a model object (used as
            given), a weights path, or None (the shipped weights ``vpcnet/weights/<model>_<preset>.pt``).
            Ignored for the template; refused for files and plugins.
        preset: the preset the weights must have ('cpu' or 'paper'); weights of another model or preset
            are refused (:func:`check_config`).

    Raises:
        DataError: unknown model, missing or unreadable weights, weights of another model or preset; a
            files folder or plugin that cannot be used.
    """  # noqa: E501
    if isinstance(weights, Completer):
        return weights
    suffix = fit_suffix(model_name)
    if suffix:
        base = make_completer(model_name[:-len(suffix)], weights, preset, batch, template_points, cache_dir)
        if suffix == REBOX_SUFFIX:
            method = ReboxMethod(base, template_points, cache_dir)
        elif suffix == CANON_SUFFIX:
            method = CanonMethod(base)
        else:
            method = FittedMethod(base, keep_heading=FIT_SUFFIXES[suffix])
        return Completer(method, method.fingerprint, method.info, label=model_name)
    canon = canon_spec(model_name)
    if canon:
        base = make_completer(canon[0], weights, preset, batch, template_points, cache_dir)
        method = CanonMethod(base, canon[1])
        return Completer(method, method.fingerprint, method.info, label=model_name)
    if model_name in TEMPLATES:
        method = (TemplateMethod if model_name == "template" else FittedTemplateMethod)(template_points, cache_dir)
        return Completer(method, method.fingerprint, method.info)
    own = weights_spec(model_name)
    if own is not None:
        if weights is not None:
            raise DataError(weights, f"--weights does not apply to --model {model_name} (it names its weights)")
        model_name, weights = own
    if model_name not in COMPLETION_MODELS:
        if not is_known_model(model_name):
            raise DataError(None, f"unknown model '{model_name}'; choose one of {', '.join(COMPLETION_MODELS)}, "
                                  "files:DIR or package.module:factory")
        if weights is not None:
            raise DataError(weights, f"--weights does not apply to --model {model_name}")
        if model_name.startswith(FILES_PREFIX):
            method = FilesMethod(model_name[len(FILES_PREFIX):])
            return Completer(method, method.fingerprint, method.info, label=model_name)
        method = plugin_method(model_name)
        fp = method_fingerprint(method, model_name)
        return Completer(method, fp, {"plugin": model_name}, label=model_name)
    if weights is not None and not isinstance(weights, (str, os.PathLike)):
        return _network(weights, None, batch)
    from vpcnet.weights import load_model, shipped_path
    from vpcnet.zoo import preset_names

    if preset not in preset_names:
        raise DataError(None, f"unknown preset '{preset}'; choose one of {', '.join(preset_names)}")
    path = Path(weights) if weights is not None else shipped_path(model_name, preset)
    model, info = load_model(path)
    check_config(model.config, model_name, preset, path)
    return _network(model, info, batch)


def completer_for(config, model=None, cache_dir: str | Path | None = None, *, name: str | None = None) -> Completer:
    """The completer of a run's configuration: :func:`make_completer` with the completion settings every
    harness configuration carries (``model``, ``preset``, ``batch``, ``template_points``).

    Args:
        config: a run configuration (:class:`harness.protocols.registration.RegistrationConfig`,
            :class:`harness.protocols.completeness.CompletenessConfig`, :class:`harness.protocols.shape.ShapeConfig`,
            :class:`harness.protocols.pose.PoseConfig`, ...).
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

    ``refine_with_input`` and ``merge`` may differ (how the refiner reads the input; the paper's KITTI setting turns
    it off); everything else must equal
    :func:`vpcnet.zoo.config_for` ``(model_name, preset)``.
    """
    import dataclasses

    from vpcnet.zoo import config_for, name_of, preset_names

    have = name_of(cfg)
    if have != model_name:
        raise DataError(path, f"weights of another model ({have}), not {model_name}")
    skip = {"refine_with_input", "merge", "num_output"}

    def differs(p: str) -> list[str]:
        want = config_for(model_name, p)
        return [f.name for f in dataclasses.fields(cfg) if f.name not in skip
                and getattr(cfg, f.name) != getattr(want, f.name)]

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
    from harness.runs.run_folder import save_npy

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
