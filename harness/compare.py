"""``harness registration --compare``: the same pairs with completions in different boxes, side by side.

Variants, each a full registration run in its own sub-folder of ``out`` (sharing ``out/completions``
and one ICP process pool):

- ``gt``: the network's completions in the labelled boxes;
- ``noisy``: in labelled boxes with pose noise;
- ``estimated``: in boxes fitted to the partial points;
- ``template-gt``, ``template-noisy``, ``template-estimated``: the fixed template car (no network) in
  the same three kinds of boxes: what the box alone gives.

(With ``model='template'`` only the three template variants run.) ``out/summary.md`` and
``out/summary.json`` put them side by side; ``out/timings.json`` sums the stages of the variants
(:mod:`harness.timing`; each variant's own are in its folder).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from kitti_io.drive import Drive
from kitti_io.errors import DataError

from .box_sources import BOX_SOURCES
from .registration import RegistrationConfig, RegistrationResult, run_registration

__all__ = ["compare_variants", "run_compare"]

MANIFEST = "compare.json"


def compare_variants(config: RegistrationConfig) -> list[tuple[str, RegistrationConfig]]:
    """(label, config) of each variant, from the settings of ``config`` (its box source's noise settings kept)."""
    bs = config.box_source
    models = [config.model] + (["template"] if config.model != "template" else [])
    out = []
    for model in models:
        for name in BOX_SOURCES:
            label = name if model == config.model and model != "template" else f"template-{name}"
            out.append((label, dataclasses.replace(config, model=model, box_source=dataclasses.replace(bs, name=name))))
    return out


def run_compare(drive: Drive, out: str | Path, config: RegistrationConfig | None = None, model=None,
                frames: list[int] | None = None, workers: int = 1, progress: bool | None = None,
                figures: bool = True, argv: list[str] | None = None,
                kitti_root: str | Path | None = None, cache_dir: str | Path | None = None, timer=None
                ) -> dict[str, RegistrationResult]:
    """Run every variant of :func:`compare_variants` and write the side-by-side summary.

    ``cache_dir``: the completion cache shared by the variants (default ``out/completions``).
    ``timer``: a :class:`harness.timing.StageTimer` to book the stages in (default a new one); its
    result, the variants' stages included, is written to ``out/timings.json``.

    Returns:
        label -> :class:`~harness.registration.RegistrationResult`.
    """
    from kitti_io.provenance import provenance

    from .completions import make_completer
    from .inputs import load_crops
    from .report import write_compare_report
    from .timing import StageTimer, write_timings

    timer = timer if timer is not None else StageTimer()
    config = config or RegistrationConfig()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(out, "output path exists and is not a folder")
    variants = compare_variants(config)
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise DataError(out, "output folder is not empty and holds no earlier --compare run; choose another --out")
    cache = Path(cache_dir) if cache_dir is not None else out / "completions"
    network = None
    if config.model != "template":
        with timer.stage("complete"):
            network = make_completer(config.model, model, config.preset, config.batch)
    with timer.stage("load"):
        crops = load_crops(drive, frames, config.classes, config.interval, progress)
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).write_text(json.dumps({"variants": [v for v, _ in variants], "config": config.to_dict()}, indent=1))
    results: dict[str, RegistrationResult] = {}
    from .registration import make_executor

    executor = make_executor(workers) if workers > 1 else None
    try:
        for label, cfg in variants:
            results[label] = run_registration(
                drive, out / label, cfg, model=network if cfg.model != "template" else None, frames=frames,
                workers=workers, progress=progress, cache_dir=cache, figures=figures, argv=argv,
                kitti_root=kitti_root, executor=executor, crops=crops)
            timer.merge(results[label].timings)
    finally:
        if executor is not None:
            with timer.stage("icp"):  # the workers' exit belongs to ICP
                executor.shutdown(wait=True, cancel_futures=True)
    prov = provenance({"variants": {l: c.to_dict() for l, c in variants}, "workers": workers,
                       "kitti_root": None if kitti_root is None else str(kitti_root)}, argv)
    with timer.stage("write"):
        write_compare_report(out, [(l, r.summary) for l, r in results.items()], prov)
    write_timings(out, timer.result(), {"seq": drive.name, "variants": {l: r.timings for l, r in results.items()},
                                        "workers": workers})
    return results
