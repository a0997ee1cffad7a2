"""``harness registration --compare``: the same pairs with completions in different boxes, side by side.

Variants, each a full registration run in its own sub-folder of ``out`` (sharing ``out/completions``
and one ICP process pool, or the Dask cluster of ``--scheduler``):

- ``gt``: the network's completions in the labelled boxes;
- ``noisy``: in labelled boxes with pose noise;
- ``estimated``: in boxes fitted to the partial points;
- ``detected``: in boxes fitted to the clusters of the detection pipeline (:mod:`harness.inputs.detection`),
  whose crops (the clusters) are also the partial inputs of that variant;
- ``template-gt``, ``template-noisy``, ``template-estimated``, ``template-detected``: the fixed template
  car (no network) in the same four kinds of boxes: what the box alone gives.

(With ``model='template'`` only the three template variants run.) ``out/summary.md`` and
``out/summary.json`` put them side by side, with track-resampled intervals, and compare each network
variant's completed errors with those of the template in the same kind of boxes
(:func:`compare_completed`); ``out/timings.json`` sums the stages of the variants
(:mod:`harness.runs.timing`; each variant's own are in its folder).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from harness.completion.completer import completer_for
from harness.inputs.box_sources import SOURCES
from harness.inputs.crops import load_crops, require_pairs
from harness.metrics.registration_stats import compare_completed
from harness.protocols.registration import RegistrationConfig, RegistrationResult, run_registration
from harness.runs.executor import make_executor
from harness.runs.run_context import RunContext
from harness.runs.run_folder import guarded, write_json
from kitti_io.drive import Drive

__all__ = ["compare_variants", "run_compare", "template_partners", "compare_completed"]

MANIFEST = "compare.json"


def compare_variants(config: RegistrationConfig) -> list[tuple[str, RegistrationConfig]]:
    """(label, config) of each variant, from the settings of ``config`` (its box source's noise settings kept)."""
    bs = config.box_source
    models = [config.model] + (["template"] if config.model != "template" else [])
    out = []
    for model in models:
        for name in [n for n, cls in SOURCES.items() if cls.in_compare]:
            label = name if model == config.model and model != "template" else f"template-{name}"
            out.append((label, dataclasses.replace(config, model=model, box_source=dataclasses.replace(bs, name=name))))
    return out


def template_partners(variants: list[tuple[str, RegistrationConfig]]) -> dict[str, str]:
    """Network variant label -> the label of the template variant with the same box source (from
    :func:`compare_variants`); template variants have no partner."""
    templates = {cfg.box_source.name: label for label, cfg in variants if cfg.model == "template"}
    return {label: templates[cfg.box_source.name] for label, cfg in variants
            if cfg.model != "template" and cfg.box_source.name in templates}




@guarded("registration --compare")
def run_compare(drive: Drive, ctx: RunContext | str | Path, config: RegistrationConfig | None = None, model=None,
                frames: list[int] | None = None) -> dict[str, RegistrationResult]:
    """Run every variant of :func:`compare_variants` into ``ctx.out/<variant>/`` and write the side-by-side
    summary.

    ``ctx`` (:class:`harness.runs.run_context.RunContext` or a path): its completion cache is shared by the
    variants; its timer gets every variant's stages and is written to ``ctx.out/timings.json``; its
    executor runs every variant's ICP (left open), else one local pool of ``ctx.workers`` processes is
    made for all of them when ``ctx.workers > 1``.

    Returns:
        label -> :class:`~harness.protocols.registration.RegistrationResult`.
    """
    from harness.reports.report import write_compare_report
    from harness.runs.timing import write_timings

    ctx = RunContext.of(ctx)
    config = config or RegistrationConfig()
    timer = ctx.timer
    variants = compare_variants(config)
    network = None
    if config.model != "template":
        with timer.stage("complete"):
            network = completer_for(config, model)
    with timer.stage("load"):
        crops, own = _load_variant_crops(drive, frames, config, variants, ctx.progress)
    # none (one frame, --interval past the range): one line, no variant run
    require_pairs(crops, config.interval, drive)
    write_json(ctx.out / MANIFEST, {"variants": [v for v, _ in variants], "config": config.to_dict()})
    owned = make_executor(ctx.workers) if ctx.executor is None and ctx.workers > 1 else None
    if owned is not None:
        ctx = dataclasses.replace(ctx, executor=owned)
    results: dict[str, RegistrationResult] = {}
    try:
        for label, cfg in variants:
            results[label] = run_registration(
                drive, ctx.sub(ctx.out / label, cache_dir=ctx.cache), cfg,
                model=network if cfg.model != "template" else None,
                crops=own.get(cfg.box_source, crops))
            timer.merge(results[label].timings)
    finally:
        if owned is not None:
            with timer.stage("icp"):  # the workers' exit belongs to ICP
                owned.close()
    prov = ctx.provenance({"variants": {l: c.to_dict() for l, c in variants}, "workers": ctx.workers,
                           "executor": ctx.describe_executor(),
                           "kitti_root": None if ctx.kitti_root is None else str(ctx.kitti_root)})
    with timer.stage("write"):
        comparisons = {label: {"against": ref, **compare_completed(results[label].pairs, results[ref].pairs)}
                       for label, ref in template_partners(variants).items()}
        write_compare_report(ctx.out, [(l, r.summary) for l, r in results.items()], prov, comparisons)
    write_timings(ctx.out, timer.result(), {"seq": drive.name, "variants": {l: r.timings for l, r in results.items()},
                                            "workers": ctx.workers, "executor": ctx.describe_executor()})
    return results


def _load_variant_crops(drive: Drive, frames, config: RegistrationConfig, variants, progress):
    """The crops of the labelled boxes, and box source -> its own crops for each variant's source that cuts
    crops of its own (``cuts_crops``: the detected source)."""
    crops = load_crops(drive, frames, config.classes, config.interval, progress, pairs=config.pairs)
    own = {}
    for _, cfg in variants:
        bs = cfg.box_source
        if bs.cuts_crops and bs not in own:
            own[bs] = load_crops(drive, frames, config.classes, config.interval, progress, box_source=bs,
                                      pairs=config.pairs, notes=False)  # the NaN/inf note was said by the first read
    return crops, own
