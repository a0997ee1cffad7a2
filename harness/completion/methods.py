"""Completion methods: one protocol for the shipped networks, the template, outside methods' files and plugins.

A **completion method** works in the canonical frame of each crop's box (docs/design.md: x along the
length, y up, z across, car length 1, the box centre at the origin). It is any object with

- ``name`` (str): how the summaries name it;
- ``complete(clouds, boxes) -> list of (M_i, 3) arrays``: ``clouds`` are K partial clouds (N_i, 3) in the
  canonical frame of their boxes, ``boxes`` the K boxes (:class:`kitti_io.boxes.Box`, velodyne frame; most
  methods need only the clouds, the template needs the box sizes), batched as the method likes; it
  returns one completion per cloud, canonical frame, any M_i >= 1;
- optionally ``fingerprint`` (str): what identifies its results (e.g. the sha256 of its weights). The
  completion cache and the run manifests key on it, so a method whose output changes must change it;
- or, instead of ``complete``, ``complete_crops(crops)`` (used when present): the crops as scanned
  (K pairs (points (N_i, >=3) sensor frame, box)) in, canonical completions out, for a method that
  needs the scanned points themselves (:class:`FilesMethod` finds its files by them).

:class:`harness.completion.completer.Completer` wraps a method: it maps each crop to its box's canonical frame,
calls the method, checks what comes back (one finite (M, 3) array per crop, M >= 1) and maps it back to
the velodyne frame. Every ``--model`` goes through that one path:

- a network of :mod:`vpcnet.zoo` (``vpcnet``, ``pcn``, ...): :class:`NetworkMethod`;
- ``template``: :class:`TemplateMethod`, the fixed template car stretched to each box;
- ``template_fit``: :class:`FittedTemplateMethod`, the same car fitted to the crop's points inside the box
  (yaw, shift, scale, and the better of the two headings by a criterion that uses no label): what
  following the vehicle costs with no learning at all;
- ``NAME+fit`` (any model above or below): :class:`FittedMethod`, that model's completions fitted to the crop's
  points the same way (:func:`fit_to_points`): its shape, made to follow the vehicle by construction;
- ``NAME+rebox``: :class:`ReboxMethod`, the crop's box first re-fitted to its points by ``template_fit``'s fit
  (turned, shifted and scaled as the fitted template was), then NAME's completion made in that box: the network
  sees its points where a perfect box would put them (canonicalise by a label-free fit, complete, map back);
- ``NAME+canon``: :class:`CanonMethod`, the same with the box corrected by a learned box corrector
  (:mod:`vpcnet.box_net`, trained to say how the points sit in a wrong box) instead of the template's fit;
- ``files:DIR``: :class:`FilesMethod`, completions an outside method wrote for the crops of ``harness export``;
- ``package.module:factory``: a Python plugin, ``factory()`` returns a method (:func:`plugin_method`); an
  installed package can also register ``factory`` under the entry point group :data:`ENTRY_POINT_GROUP`,
  and ``--model NAME`` then finds it by its entry point name.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from kitti_io.boxes import Box
from kitti_io.errors import DataError

__all__ = ["CompletionMethod", "NetworkMethod", "TemplateMethod", "FittedTemplateMethod", "FittedMethod",
           "fit_to_points",
           "FIT_SUFFIX", "ALIGN_SUFFIX", "FIT_SUFFIXES", "REBOX_SUFFIX", "MODEL_SUFFIXES", "ReboxMethod", "refit_box",
           "CANON_SUFFIX", "CanonMethod",
           "FilesMethod", "plugin_method",
           "ENTRY_POINT_GROUP", "FILES_PREFIX", "FILE_FRAMES", "is_plugin_spec", "entry_point_names",
           "crop_digest"]

ENTRY_POINT_GROUP = "vpc_harness.completers"
FILES_PREFIX = "files:"
#: the frames a files method's completions may be in (``completions.json`` ``"frame"``)
FILE_FRAMES = ("canonical", "sensor")
FILES_MANIFEST = "completions.json"
EXPORT_TABLE = "crops.csv"
_SUFFIXES = (".npy", ".pcd", ".ply")


@runtime_checkable
class CompletionMethod(Protocol):
    """The protocol (module docstring): ``name`` and ``complete(clouds, boxes)``, canonical frame."""

    name: str

    def complete(self, clouds: Sequence[np.ndarray], boxes: Sequence[Box]) -> list[np.ndarray]:
        ...  # pragma: no cover


class NetworkMethod:
    """A completion network of :mod:`vpcnet` in eval mode (:func:`vpcnet.complete.complete_canonical`),
    ``batch`` clouds per forward pass; ``info``: the weights' name, path and sha256 (the fingerprint)."""

    def __init__(self, model, info: dict, batch: int = 32):
        self.model = model.eval()
        self.batch = int(batch)
        self.info = info
        self.name = str(info["name"])
        self.fingerprint = str(info["sha256"])

    def complete(self, clouds, boxes):
        from vpcnet.complete import complete_canonical

        return complete_canonical(self.model, list(clouds), batch=self.batch)


class TemplateMethod:
    """The fixed template car (:mod:`harness.completion.template`, unit-cube normalised) stretched to each box: its
    length stays 1, its height and width become the box's ``h / l`` and ``w / l`` (canonical y and z)."""

    def __init__(self, n_points: int = 1024, cache_dir: str | Path | None = None):
        from harness.completion.template import TEMPLATE_VEHICLES, template_fingerprint

        self.n_points = int(n_points)
        self.cache_dir = cache_dir
        self._template: np.ndarray | None = None
        self.name = "template"
        self.fingerprint = template_fingerprint(n_points)
        self.info = {"name": "template", "sha256": self.fingerprint, "path": None, "n_points": int(n_points),
                     "vehicles": [list(v) for v in TEMPLATE_VEHICLES]}

    @property
    def template(self) -> np.ndarray:
        """(n_points, 3) the template (made, or read from ``cache_dir``, on first use)."""
        if self._template is None:
            from harness.completion.template import template_canonical

            self._template = template_canonical(self.n_points, self.cache_dir)
        return self._template

    def complete(self, clouds, boxes):
        t = np.asarray(self.template, dtype=np.float64)
        return [t * np.array([1.0, b.h / b.l, b.w / b.l]) for b in boxes]


class FittedTemplateMethod(TemplateMethod):
    """The fixed template car fitted to the crop's points inside its box (``--model template_fit``).

    For each scale of :attr:`scales` (about the box centre), the stretched template is aligned to the
    crop's points by :func:`harness.completion.pose_refine.align_completion` (yaw starts of
    :class:`harness.completion.pose_refine.RefineParams`, each also turned by 180 deg; 4-DoF point-to-point ICP;
    scored by
    the capped partial-to-template distance plus the share of template points in observed free space: no
    label is used); the scale and start with the lowest criterion win. Crops with fewer than
    ``RefineParams.min_align_points`` points get the fixed template. Works on the crops as scanned
    (``complete_crops``), since the free-space test needs the sensor at the origin.
    """

    scales = (0.9, 0.95, 1.0, 1.05, 1.1)

    def __init__(self, n_points: int = 1024, cache_dir: str | Path | None = None):
        from harness.completion.pose_refine import ALIGN_SOLVER, RefineParams

        super().__init__(n_points, cache_dir)
        self.params = RefineParams()
        self.name = "template_fit"
        blob = json.dumps({"template": self.fingerprint, "scales": self.scales, "params": repr(self.params),
                           "solver": ALIGN_SOLVER})
        self.fingerprint = hashlib.sha256(blob.encode()).hexdigest()
        self.info = {**self.info, "name": "template_fit", "sha256": self.fingerprint, "scales": list(self.scales)}

    def fit(self, points: np.ndarray, box: Box) -> tuple[np.ndarray, dict]:
        """(M, 3) the fitted template, velodyne frame, and ``{"scale", "theta", "t", "criterion"}``."""
        from harness.completion.template import place_template

        return fit_to_points(points, place_template(box, self.template), box, self.params, self.scales)

    def complete_crops(self, crops):
        from kitti_io.canonical import to_canonical

        return [to_canonical(self.fit(p, b)[0], b) for p, b in crops]


def fit_to_points(points: np.ndarray, placed: np.ndarray, box: Box, params, scales) -> tuple[np.ndarray, dict]:
    """A completion ``placed`` (M, 3), velodyne frame, fitted to the crop's ``points`` (N, >=3) inside ``box``.

    For each scale of ``scales`` (about the box centre) the scaled completion is aligned to the points by
    :func:`harness.completion.pose_refine.align_completion` (``params``: yaw starts, each also turned by 180 deg;
    4-DoF ICP;
    the label-free criterion: capped partial-to-completion distance plus the share of completion points in
    observed free space); the lowest criterion wins. Fewer than ``params.min_align_points`` points: ``placed``
    as it is. Returns the fitted (M, 3) cloud and ``{"scale", "theta", "t", "criterion"}``.
    """
    from harness.completion.pose_refine import align_completion, move_about

    p = np.asarray(points, dtype=np.float64)[:, :3]
    placed = np.asarray(placed, dtype=np.float64)
    if len(p) < params.min_align_points:
        return placed, {"scale": 1.0, "theta": 0.0, "t": [0.0, 0.0, 0.0], "criterion": float("nan")}
    centre = box.center
    best = None
    for s in scales:
        body = (placed - centre) * s + centre
        res = align_completion(p, body, centre, params)
        if best is None or res["criterion"] < best[1]["criterion"]:
            best = (body, res, s)
    body, res, s = best
    return move_about(body, centre, res["theta"], res["t"]), {"scale": s, "theta": res["theta"],
                                                        "t": res["t"].tolist(), "criterion": res["criterion"]}


#: ``--model NAME+fit``: any completion model's output fitted to the crop's points (:class:`FittedMethod`)
FIT_SUFFIX = "+fit"
#: ``--model NAME+align``: the same fit with the completion's own heading kept (no 180-deg alternative)
ALIGN_SUFFIX = "+align"
#: each suffix and whether its fit keeps the completion's heading
FIT_SUFFIXES = {FIT_SUFFIX: False, ALIGN_SUFFIX: True}


class FittedMethod:
    """Any completion model's completions fitted to the crop's points inside the box (``--model NAME+fit``).

    ``base`` (a :class:`harness.completion.completer.Completer`) completes the crops in their boxes as usual; each
    completion is then moved by :func:`fit_to_points` with :class:`FittedTemplateMethod`'s scales and
    :class:`harness.completion.pose_refine.RefineParams`: the same fit as ``template_fit``, applied to the network's own
    shape. So the completion follows the points by construction (structural following, no training), with the
    fit's label-free criterion choosing yaw, shift, scale and heading. Crops with fewer than
    ``RefineParams.min_align_points`` points keep the base completion.

    ``keep_heading`` (``--model NAME+align``): the yaw starts without their 180-deg turns, so the completion keeps
    the heading its model gave it and the fit only turns it by small angles, shifts and scales it: for a model
    that turns its completion with the points by itself (a box-error-trained network), whose heading the fit's
    criterion would otherwise decide again.
    """

    scales = FittedTemplateMethod.scales

    def __init__(self, base, keep_heading: bool = False):
        import dataclasses

        from harness.completion.pose_refine import ALIGN_SOLVER, RefineParams

        self.base = base
        self.params = dataclasses.replace(RefineParams(), flip=False) if keep_heading else RefineParams()
        self.keep_heading = keep_heading
        self.name = f"{base.name}{ALIGN_SUFFIX if keep_heading else FIT_SUFFIX}"
        blob = json.dumps({"base": base.fingerprint, "fit": "fit_to_points", "scales": self.scales,
                           "params": repr(self.params), "solver": ALIGN_SOLVER})
        self.fingerprint = hashlib.sha256(blob.encode()).hexdigest()
        self.info = {"name": self.name, "sha256": self.fingerprint, "path": base.info.get("path"),
                     "scales": list(self.scales),
                     "base": {k: v for k, v in base.info.items() if k != "model_config"}}

    def complete_crops(self, crops):
        from kitti_io.canonical import to_canonical

        crops = list(crops)
        placed = self.base.complete(crops)
        return [to_canonical(fit_to_points(p, c, b, self.params, self.scales)[0], b)
                for (p, b), c in zip(crops, placed)]


#: ``--model NAME+rebox``: NAME's completion made in the box re-fitted to the crop's points (:class:`ReboxMethod`)
REBOX_SUFFIX = "+rebox"
#: ``--model NAME+canon``: NAME's completion made in the box the learned corrector gives (:class:`CanonMethod`)
CANON_SUFFIX = "+canon"
#: every suffix a model name may end with, each making a method of the model before it
MODEL_SUFFIXES = (*FIT_SUFFIXES, REBOX_SUFFIX, CANON_SUFFIX)


def refit_box(box: Box, fit: dict) -> Box:
    """``box`` moved and scaled as :func:`fit_to_points` moved and scaled the completion placed in it: turned by
    ``fit["theta"]`` (radians) about its centre, the centre shifted by ``fit["t"]`` (3,), every size times
    ``fit["scale"]`` about the centre (so the bottom moves by half the change of height)."""
    s = float(fit["scale"])
    c = box.center + np.asarray(fit["t"], dtype=np.float64)
    h = box.h * s
    yaw = (box.yaw + float(fit["theta"]) + np.pi) % (2.0 * np.pi) - np.pi
    return Box(float(c[0]), float(c[1]), float(c[2] - h / 2.0), box.l * s, box.w * s, h, float(yaw))


class _BoxedMethod:
    """A method that first estimates each crop's box from its points (``boxes(crops)``) and lets ``base`` complete
    the crop in that box; the completion comes back in the given box's canonical frame. ``harness pose`` takes
    such a method's boxes as its pose estimate."""

    def complete_crops(self, crops):
        from kitti_io.canonical import to_canonical

        crops = list(crops)
        boxes = self.boxes(crops)
        placed = self.base.complete([(p, b2) for (p, _), b2 in zip(crops, boxes)])
        return [to_canonical(c, b) for c, (_, b) in zip(placed, crops)]


class ReboxMethod(_BoxedMethod):
    """Any completion model's completion made in the crop's box re-fitted to its points (``--model NAME+rebox``).

    The fixed template is fitted to the crop's points inside the given box exactly as ``template_fit`` fits it
    (:meth:`FittedTemplateMethod.fit`: yaw starts each also turned by 180 deg, the yaw ICP, scales 0.9-1.1, the
    label-free criterion); the box is moved and scaled by the same motion (:func:`refit_box`) and ``base`` (a
    :class:`harness.completion.completer.Completer`) completes the crop in that box. So a network trained in
    perfect boxes meets its points where a perfect box would put them, and its completion sits where the fitted
    template sat: it follows the vehicle as far as the template's fit does, with the network's shape. Crops with
    fewer than ``RefineParams.min_align_points`` points keep their box.
    """

    def __init__(self, base, template_points: int = 1024, cache_dir: str | Path | None = None):
        self.base = base
        self.fitter = FittedTemplateMethod(template_points, cache_dir)
        self.name = f"{base.name}{REBOX_SUFFIX}"
        blob = json.dumps({"base": base.fingerprint, "rebox": self.fitter.fingerprint})
        self.fingerprint = hashlib.sha256(blob.encode()).hexdigest()
        self.info = {"name": self.name, "sha256": self.fingerprint, "path": base.info.get("path"),
                     "fit": self.fitter.info["sha256"],
                     "base": {k: v for k, v in base.info.items() if k != "model_config"}}

    def boxes(self, crops) -> list[Box]:
        """The re-fitted box of each crop (K pairs (points (N_i, >=3) velodyne frame, box))."""
        return [refit_box(b, self.fitter.fit(p, b)[1]) for p, b in crops]


class CanonMethod(_BoxedMethod):
    """Any completion model's completion made in the crop's box corrected by a learned box corrector
    (``--model NAME+canon``; :mod:`vpcnet.box_net`).

    The corrector reads the crop's points in the canonical frame of the given box and says how the vehicle sits
    in it (a turn, possibly round, a shift and a length ratio); the box is moved by that change
    (:func:`kitti_io.canonical.box_with_change`) and ``base`` completes the crop there, where a perfect box would
    put its points. Like ``+rebox`` it follows the vehicle by construction and keeps the base network's shape;
    unlike it the box comes from a network trained on the box-error draw, not from a fit of the template car.
    Crops with fewer than ``RefineParams.min_align_points`` points keep their box (as ``+rebox``'s do).
    ``weights``: a corrector's weights file (default: the shipped ``vpcnet/weights/boxnet_cpu.pt``; ``--model
    NAME+canon@WEIGHTS``). A file exported with ``--mirror`` has each answer merged with that of the crop's
    left-right mirror (:func:`vpcnet.box_net.mirror_average`).
    """

    def __init__(self, base, weights: str | Path | None = None):
        from harness.completion.pose_refine import RefineParams
        from vpcnet.box_net import load_box_net

        self.base = base
        self.net, net_info = load_box_net(weights)
        self.min_points = RefineParams().min_align_points
        self.mirror = bool(net_info["mirror"])
        self.name = f"{base.name}{CANON_SUFFIX}"
        key = {"base": base.fingerprint, "canon": net_info["sha256"], "min_points": self.min_points}
        if self.mirror:  # only then, so that the completions of files without the flag keep their fingerprints
            key["mirror"] = True
        blob = json.dumps(key)
        self.fingerprint = hashlib.sha256(blob.encode()).hexdigest()
        self.info = {"name": self.name, "sha256": self.fingerprint, "path": base.info.get("path"),
                     "box_net": net_info, "base": {k: v for k, v in base.info.items() if k != "model_config"}}

    def boxes(self, crops) -> list[Box]:
        """The corrected box of each crop (K pairs (points (N_i, >=3) velodyne frame, box))."""
        from vpcnet.box_net import correct_boxes

        return correct_boxes(self.net, crops, mirror=self.mirror, min_points=self.min_points)


# ------------------------------------------------------------------------------------------- files


def crop_digest(points: np.ndarray) -> str:
    """The digest of a crop as scanned (``crops.csv`` ``crop_sha256``): sha256 of its xyz as float32 bytes
    (N, 3), first 40 hex digits."""
    xyz = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float32) + np.float32(0.0)  # -0.0 -> 0.0
    return hashlib.sha256(xyz.tobytes()).hexdigest()[:40]


class FilesMethod:
    """Completions that an outside method wrote for the crops of ``harness export``
    (:mod:`harness.protocols.export_pcn`).

    ``DIR`` holds one completion per exported crop, ``<id>.npy``, ``<id>.pcd`` or ``<id>.ply``, named by the
    crop's id in the export's ``crops.csv``. The crop a run asks for is found by the digest of its points
    (``crop_sha256``, :func:`crop_digest`) or, in a table without one, by its box (x, y, z, l, w, h, yaw, to
    1e-6) and point count; its box must be the exported one (to 1e-6), so completions made in other boxes
    (another ``--box-source``, other noise) are refused rather than used. ``DIR/completions.json``
    (optional) says ``{"frame": "canonical" | "sensor", "export": "<folder with crops.csv>"}``; defaults:
    the canonical frame, and ``crops.csv`` in ``DIR`` or its parent. The fingerprint hashes every
    completion file, so other files are other results.

    Raises (at construction, one line each): no completions folder, no or a bad ``completions.json``, no
    ``crops.csv``; at :meth:`complete`: a crop the export does not hold, missing completions (counted,
    the first few named), an empty or non-finite one (named).
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DataError(self.folder, "no such folder of completions (--model files:DIR)")
        self.frame, export = self._manifest()
        self.table = self._read_export(export)
        self.files = {p.stem: p for p in sorted(self.folder.iterdir()) if p.suffix.lower() in _SUFFIXES}
        h = hashlib.sha256(f"files:{self.frame}".encode())
        for stem, path in sorted(self.files.items()):
            h.update(stem.encode())
            h.update(hashlib.sha256(path.read_bytes()).digest())
        self.fingerprint = h.hexdigest()
        self.name = f"files:{self.folder.name}"
        self.info = {"name": self.name, "sha256": self.fingerprint, "path": str(self.folder), "frame": self.frame,
                     "export": str(export), "completions": len(self.files)}

    def _manifest(self) -> tuple[str, Path]:
        path = self.folder / FILES_MANIFEST
        m = {}
        if path.is_file():
            try:
                m = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as e:
                raise DataError(path, f"not valid JSON ({e})") from None
            if not isinstance(m, dict):
                raise DataError(path, "must hold a JSON object with 'frame' and/or 'export'")
        frame = m.get("frame", "canonical")
        if frame not in FILE_FRAMES:
            raise DataError(path, f"unknown frame '{frame}'; choose one of {', '.join(FILE_FRAMES)}")
        if "export" in m:
            export = (self.folder / str(m["export"])).resolve()
        else:
            export = next((d for d in (self.folder, self.folder.parent) if (d / EXPORT_TABLE).is_file()),
                          self.folder)
        return frame, export

    def _read_export(self, export: Path):
        import pandas as pd

        path = export / EXPORT_TABLE
        if not path.is_file():
            raise DataError(path, f"no crops table of harness export: put {FILES_MANIFEST} with "
                                  "{\"export\": \"<export folder>\"} into the completions folder")
        try:
            table = pd.read_csv(path)
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise DataError(path, f"cannot read the crops table ({e})") from None
        need = ["id", "n_points", "x", "y", "z", "l", "w", "h", "yaw"]
        missing = [c for c in need if c not in table.columns]
        if missing:
            raise DataError(path, f"not a crops table of harness export: missing columns {', '.join(missing)}")
        return table

    def _ids(self, crops: Sequence[tuple[np.ndarray, Box]]) -> list[str]:
        """The export id of each crop: by its points' digest (``crop_sha256``, :func:`crop_digest`), else by
        its box (to 1e-6) and point count, refusing a crop the export does not hold or cannot tell apart."""
        ref = self.table[["x", "y", "z", "l", "w", "h", "yaw"]].to_numpy(dtype=np.float64)
        n_ref = self.table["n_points"].to_numpy(dtype=np.int64)
        if "crop_sha256" in self.table.columns:
            row_of = {d: k for k, d in enumerate(self.table["crop_sha256"].astype(str))}
            ids = []
            for p, b in crops:
                k = row_of.get(crop_digest(p))
                if k is None:
                    raise DataError(self.folder,
                                    f"a crop of {len(p)} points in box {np.round(b.as_array(), 3).tolist()} "
                                    f"is not in the export's {EXPORT_TABLE}: export and evaluate the same "
                                    "sequence, frames and classes")
                if np.abs(ref[k] - b.as_array()).max() > 1e-6:
                    raise DataError(self.folder, f"crop {self.table['id'].iloc[k]} was exported in another box than "
                                                 "this run completes it in: evaluate with the export's --box-source "
                                                 "(and noise settings)")
                ids.append(str(self.table["id"].iloc[k]))
            return ids
        ids = []
        for p, b in crops:
            near = np.flatnonzero(np.abs(ref - b.as_array()).max(axis=1) <= 1e-6)
            hit = near[n_ref[near] == len(p)]
            if len(hit) != 1:
                why = "is not in" if len(hit) == 0 else "is not the only one of its box and size in"
                raise DataError(self.folder,
                                f"a crop of {len(p)} points in box {np.round(b.as_array(), 3).tolist()} {why} "
                                f"the export's {EXPORT_TABLE}: export and evaluate with the same "
                                "sequence, frames, classes and --box-source")
            ids.append(str(self.table["id"].iloc[int(hit[0])]))
        return ids

    def complete_crops(self, crops) -> list[np.ndarray]:
        """The completions of ``crops`` (K pairs (points (N_i, >=3) sensor frame, as scanned; box)),
        canonical frame: the files need the crops as scanned to find them (:func:`crop_digest`)."""
        from kitti_io.canonical import to_canonical
        from kitti_io.pointio import read_points

        crops = list(crops)
        boxes = [b for _, b in crops]
        ids = self._ids(crops)
        missing = [i for i in ids if i not in self.files]
        if missing:
            shown = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
            raise DataError(self.folder, f"{len(missing)} of {len(ids)} completions missing ({shown}); complete every "
                                         "exported crop, or export only the frames that were completed")
        out = []
        for i, b in zip(ids, boxes):
            q = read_points(self.files[i])
            if len(q) == 0:
                raise DataError(self.files[i], "empty completion")
            if not np.isfinite(q).all():
                raise DataError(self.files[i], f"completion holds NaN or inf ({int((~np.isfinite(q).all(1)).sum())} "
                                               "points)")
            out.append(to_canonical(q, b) if self.frame == "sensor" else q)
        return out


# ------------------------------------------------------------------------------------------ plugins


def is_plugin_spec(model: str) -> bool:
    """True for ``package.module:factory`` (a colon, not ``files:``)."""
    return ":" in model and not model.startswith(FILES_PREFIX)


def entry_point_names() -> dict[str, object]:
    """Installed plugins: entry point name -> its entry point (group :data:`ENTRY_POINT_GROUP`)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def plugin_method(spec: str):
    """The method of a plugin: ``package.module:factory`` or an entry point name; ``factory()`` is called
    with no arguments and must return an object of the protocol (module docstring).

    Raises:
        DataError: the module cannot be imported, has no such factory, the factory raises, or what it
            returns has no ``name`` and ``complete``.
    """
    import importlib

    if is_plugin_spec(spec):
        module, _, attr = spec.partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except ImportError as e:
            raise DataError(None, f"--model {spec}: cannot import {module} ({type(e).__name__}: {e})") from None
        except AttributeError:
            raise DataError(None, f"--model {spec}: {module} has no {attr}") from None
    else:
        ep = entry_point_names().get(spec)
        if ep is None:
            raise DataError(None, f"--model {spec}: no such plugin")
        try:
            factory = ep.load()
        except Exception as e:  # a user's package: any error it raises is reported as one line
            raise DataError(None,
                            f"--model {spec}: cannot load entry point {ep.value} ({type(e).__name__}: {e})") from None
    try:
        method = factory()
    except Exception as e:  # the plugin's own code
        raise DataError(None, f"--model {spec}: the factory raised {type(e).__name__}: {e}") from None
    if not isinstance(method, CompletionMethod):
        raise DataError(None, f"--model {spec}: the factory returned {type(method).__name__}, which has no name and "
                              "complete(clouds, boxes) (harness.completion.methods.CompletionMethod)")
    return method


def method_fingerprint(method, spec: str) -> str:
    """The method's ``fingerprint``, else the sha256 of the plugin spec and its module's source file (a
    plugin whose weights change without its code should give a fingerprint)."""
    fp = getattr(method, "fingerprint", None)
    if fp:
        return str(fp)
    import inspect

    h = hashlib.sha256(f"plugin:{spec}:{getattr(method, 'name', '')}".encode())
    try:
        h.update(Path(inspect.getfile(type(method))).read_bytes())
    except (TypeError, OSError):
        pass
    return h.hexdigest()
