"""The options the ``harness`` commands share, and turning them into settings.

:func:`data_options` adds the data, model, box and output options of every command that reads a
sequence (``harness/cli/__init__.py`` and ``harness/cli/pose.py``); :func:`box_source_of`, :func:`check_model`,
:func:`floats` and :func:`model_list` read them back, each refusing what only the command line can get
wrong (text that is no list of numbers, an unknown model name, ``--weights`` where none applies) with one
line naming its option (:class:`kitti_io.errors.DataError`); every float option is a finite number
(:class:`kitti_io.errors.FiniteFloat`, refused as the command line is parsed). The values themselves are checked once, by
the configuration they go into (:class:`harness.inputs.box_sources.BoxSource`, which knows its source names,
:class:`harness.inputs.detection.DetectionParams`, the commands' ``*Config``):
a :class:`kitti_io.errors.SettingError`, which :func:`kitti_io.errors.run_command` reports naming the option.
"""  # noqa: E501
from __future__ import annotations

import argparse
import dataclasses
import math

from harness.completion.spec import CompletionSpec
from kitti_io.errors import DataError, FiniteFloat

__all__ = ["data_options", "box_source_of", "check_model", "floats", "model_list", "field_default"]


def field_default(config_cls, name: str):
    """The default of the field ``name`` of the dataclass ``config_cls``: the one place an option's default is
    stated is its configuration, and the command line takes it from there."""
    f = {f.name: f for f in dataclasses.fields(config_cls)}[name]
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def data_options(p: argparse.ArgumentParser, models: tuple[str, ...] | None = None, box_source: str = "gt",
                 completion: bool = True) -> None:
    """The data, model, box and output options of the commands that read a sequence. ``models``: the
    default models of a command that takes a comma list of them (None: one ``--model``, default vpcnet);
    ``box_source``: the default ``--box-source``; ``completion``: False for a command that completes
    nothing (``harness export``): no ``--model``, ``--weights``, ``--preset``, ``--batch``, ``--cache`` or
    ``--no-figures``."""
    p.add_argument("--seq", required=True,
                   help="tracking_NNNN, city_NN, sim_NN, a raw drive name, or object / object:A-B (KITTI object "
                        "benchmark frames A-B: single frames, no pairs; not for registration), or pcn:DIR (a folder in "
                        "PCN's KITTI car layout, as harness export writes it; run alone); several as a comma "
                        "list and/or ranges FIRST..LAST (sim_00..sim_03, city_00..05, tracking_0000..0003), each into "
                        "DIR/<seq>/")
    p.add_argument("--kitti-root", default=None, help="KITTI root (default: $KITTI_ROOT)")
    p.add_argument("--frames", default=None,
                   help="inclusive frame range A-B, the same for every sequence (default: every frame with a scan)")
    p.add_argument("--classes", default=None, help="comma-separated classes (default: Car)")
    if completion:
        _model_options(p, models)
    _box_options(p, box_source)
    if completion:
        p.add_argument("--batch", type=int, default=field_default(CompletionSpec, "batch"),
                       help="crops per network forward pass (default %(default)s)")
    p.add_argument("--out", required=True, help="output folder (one run per folder; locked while the run works)")
    if completion:
        p.add_argument("--cache", default=None,
                       help="completion cache folder, shareable between runs (default: DIR/completions)")
        p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


#: the help of ``--preset``, completed by how weights of one's own are given to the command.
PRESET_HELP = ("the preset the weights must have, checked against them: cpu or paper (default %(default)s). A check, "
               "not a choice of weights: only cpu weights ship, so --preset paper needs paper-preset weights given as ")


def _model_options(p: argparse.ArgumentParser, models: tuple[str, ...] | None) -> None:
    """--model, --weights, --preset (:func:`data_options`)."""
    kinds = ("vpcnet, pcn, stn, stn_pfe, topnet, 3depn (shipped cpu weights), template (a fixed "
             "car in the box, no network), template_fit (the same car fitted to the crop's points in the box: "
             "yaw, shift, scale, heading), NAME@WEIGHTS (network NAME with a weights file of one's own), "
             "files:DIR (an outside method's completions of the crops of "
             "harness export) or package.module:factory (a Python plugin; or an installed plugin's name); any of "
             "them with +fit (e.g. pcn+fit: its completions fitted to the crop's points as template_fit is) or "
             "+align (the same fit keeping the completion's own heading: for networks trained with box error) or "
             "+rebox (the completion made in the box re-fitted to the crop's points by template_fit's fit) or "
             "+canon (made in the box corrected by the shipped learned box corrector, vpcnet.box_net; "
             "+canon@WEIGHTS: a corrector's weights file of one's own)")
    if models is None:
        p.add_argument("--model", default=field_default(CompletionSpec, "model"),
                       help=f"completion model: {kinds} (default %(default)s)")
    else:
        p.add_argument("--model", default=None,
                       help=f"completion models, a comma list of {kinds} "
                            f"(default {','.join(models)})")
    p.add_argument("--weights", default=None,
                   help="weights file of the --model network (default: vpcnet/weights/<model>_<preset>.pt)"
                   if models is None else
                   "not taken: use NAME@WEIGHTS in --model to give a network weights of one's own; given, it is "
                   "refused (default none: each --model name uses its shipped weights)")
    p.add_argument("--preset", default=field_default(CompletionSpec, "preset"),
                   help=PRESET_HELP + ("--weights (or --model NAME@WEIGHTS)" if models is None else "NAME@WEIGHTS"))


def _box_options(p: argparse.ArgumentParser, box_source: str) -> None:
    """--box-source and the options of the noisy, estimated, detected and tracked sources (:func:`data_options`)."""
    from harness.inputs.box_sources import choices_text

    p.add_argument("--box-source", default=box_source,
                   help=f"boxes the completions are made in: {choices_text()} (default %(default)s)")
    from harness.inputs.box_sources import BoxSource

    p.add_argument("--noise-xy", action=FiniteFloat, default=field_default(BoxSource, "sigma_xy"),
                   help="noisy boxes: sigma of x and y, metres (default %(default)g)")
    p.add_argument("--noise-yaw", action=FiniteFloat, default=field_default(BoxSource, "sigma_yaw_deg"),
                   help="noisy boxes: sigma of yaw, degrees (default %(default)g)")
    p.add_argument("--noise-seed", type=int, default=field_default(BoxSource, "seed"),
                   help="noisy boxes: base seed, drawn per crop (default %(default)s)")
    p.add_argument("--heading-prior", action="store_true",
                   help="estimated boxes: resolve the 180-degree heading ambiguity towards the labelled heading; "
                        "detected boxes: towards the region's (the detector's) heading (default: off)")
    from harness.inputs.detection import DetectionParams

    dp = DetectionParams()
    p.add_argument("--detect-offset", action=FiniteFloat, default=dp.offset_m,
                   help="detected: shift of the detector stand-in region from the labelled box, metres (default "
                        "%(default)g)")
    p.add_argument("--detect-yaw", action=FiniteFloat, default=dp.yaw_offset_deg,
                   help="detected: the region turns by up to this many degrees (default %(default)g)")
    p.add_argument("--detect-margin", action=FiniteFloat, default=dp.margin_m,
                   help="detected: the region is enlarged by this on every side, metres (default %(default)g)")
    p.add_argument("--detect-seed", type=int, default=dp.seed,
                   help="detected: seed of the region offsets (default %(default)s)")
    p.add_argument("--box-corrector", default=field_default(BoxSource, "corrector"), metavar="WEIGHTS",
                   help="tracked: the box corrector's weights file (vpcnet export-box; default: the shipped "
                        "vpcnet/weights/boxnet_cpu.pt)")
    p.add_argument("--track-window", type=int, default=field_default(BoxSource, "track_window"), metavar="N",
                   help="tracked: the crops of a track at most N frames away vote on which way each box faces "
                        "(default %(default)s, chosen on the validation drive sim_01)")


def box_source_of(args):
    """The :class:`harness.inputs.box_sources.BoxSource` of ``--box-source`` and its options.

    Raises:
        SettingError: an unknown ``--box-source``, negative ``--noise-xy`` / ``--noise-yaw`` (checked by
            :class:`~harness.inputs.box_sources.BoxSource`), ``--track-window`` under 1, a bad ``--detect-*``
            (:class:`harness.inputs.detection.DetectionParams`),
            in that order.
    """
    import dataclasses

    from harness.inputs.box_sources import BoxSource
    from harness.inputs.detection import DetectionParams

    bs = BoxSource(args.box_source, args.noise_xy, args.noise_yaw, args.noise_seed, args.heading_prior,
                   corrector=args.box_corrector, track_window=args.track_window)
    return dataclasses.replace(bs, detection=DetectionParams(
        margin_m=args.detect_margin, offset_m=args.detect_offset, yaw_offset_deg=args.detect_yaw,
        seed=args.detect_seed))


def _unknown_model(model: str, tail: str = "") -> DataError:
    from harness.completion.completer import COMPLETION_MODELS

    return DataError(None, f"unknown --model '{model}'; choose one of {', '.join(COMPLETION_MODELS)}, NAME@WEIGHTS, "
                           "files:DIR or package.module:factory, each optionally with +fit, +align, +rebox or "
                           f"+canon{tail}")


def check_model(args) -> None:
    """``--model``: a known name, ``files:DIR`` or a plugin; ``--weights`` only for a network."""
    from harness.completion.completer import COMPLETION_MODELS, TEMPLATES, is_known_model

    if not is_known_model(args.model):
        raise _unknown_model(args.model)
    if args.model in TEMPLATES and args.weights is not None:
        raise DataError(args.weights, f"--weights does not apply to --model {args.model} (no network)")
    if args.model not in COMPLETION_MODELS and args.weights is not None:
        raise DataError(args.weights, f"--weights does not apply to --model {args.model} (not a network of vpcnet)")


def floats(text: str, option: str, count: int | None = None) -> tuple[float, ...]:
    """The numbers of a comma list ``text`` of ``option`` (``count`` of them, else one or more), each
    finite; whether they are good values is the configuration's to say."""
    try:
        v = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise DataError(None, f"{option} '{text}': expected comma-separated numbers") from None
    if not v or (count is not None and len(v) != count):
        raise DataError(None, f"{option} '{text}': expected {count or 'one or more'} comma-separated numbers")
    if not all(math.isfinite(x) for x in v):
        raise DataError(None, f"{option} '{text}': every number must be finite (no nan or inf)")
    return v


def model_list(args, default: tuple[str, ...], refusal: str) -> tuple[str, ...]:
    """The models of a multi-model command's ``--model a,b,...`` (default ``default``), each a known one,
    with its ``--weights`` refused (``refusal`` says why); an empty list or a model named twice is the
    configuration's to refuse."""
    from harness.completion.completer import is_known_model

    models = default if args.model is None else tuple(m.strip() for m in args.model.split(",") if m.strip())
    for m in models:
        if not is_known_model(m):
            raise _unknown_model(m, " (a comma list)")
    if getattr(args, "weights", None) is not None:  # harness follow has no --weights at all
        raise DataError(args.weights, f"--weights does not apply to {refusal}; give a network weights of one's own "
                                      "as --model NAME@WEIGHTS")
    return models
