"""Each option's default is stated once, by its configuration: the command line's defaults, parsed from a bare
command, equal the configurations' own (issue 32 step 4)."""
import dataclasses

import pytest

from harness.cli import build_parser


def _defaults(*argv):
    return build_parser().parse_args([*argv, "--out", "o"])


def test_registration_defaults_are_the_configurations():
    from harness.cli import _registration_config
    from harness.protocols.registration import RegistrationConfig

    assert _registration_config(_defaults("registration", "--seq", "sim_00")) == RegistrationConfig()


@pytest.mark.parametrize("command, config, fields", [
    ("completeness", "harness.protocols.completeness:CompletenessConfig",
     {"model": "model", "preset": "preset", "batch": "batch", "estimator": "estimator",
      "radius_factor": "radius_factor", "radius": "radius", "depth_factor": "depth_factor", "normal_k": "normal_k"}),
    ("shape", "harness.protocols.shape:ShapeConfig",
     {"preset": "preset", "batch": "batch", "hidden_radius": "hidden_radius", "voxel": "voxel",
      "min_hidden": "min_hidden", "mmd_refs": "mmd_refs", "mmd_folder": "mmd_folder",
      "taus": lambda v: tuple(float(t) for t in v.split(",")), "mmd_forms": lambda v: tuple(v.split(","))}),
    ("follow", "harness.protocols.follow:FollowConfig",
     {"preset": "preset", "batch": "batch", "min_points": "min_points"}),
])
def test_command_defaults_are_the_configurations(command, config, fields):
    import importlib

    mod, name = config.split(":")
    cls = getattr(importlib.import_module(mod), name)
    want = cls()
    args = _defaults(command, "--seq", "sim_00")
    for field, how in fields.items():
        got = getattr(args, how) if isinstance(how, str) else how(getattr(args, field))
        assert got == getattr(want, field), (command, field, got, getattr(want, field))


def test_box_and_robustness_defaults_are_the_configurations():
    from harness.inputs.box_sources import BoxSource
    from harness.protocols.robustness import RobustnessConfig

    args = _defaults("registration", "--seq", "sim_00")
    box = BoxSource()
    assert (args.box_source, args.noise_xy, args.noise_yaw, args.noise_seed) == (box.name, box.sigma_xy,
                                                                                 box.sigma_yaw_deg, box.seed)
    r = build_parser().parse_args(["robustness", "--out", "o"])
    want = RobustnessConfig()
    assert (r.shapes, r.points, r.batch) == (want.shapes, want.n_points, want.batch)
    assert tuple(float(v) for v in r.ratios.split(",")) == tuple(want.ratios)
    assert tuple(float(v) for v in r.elevation.split(",")) == tuple(want.elevation_deg)
    assert {f.name for f in dataclasses.fields(RobustnessConfig)} >= {"shapes", "n_points", "batch", "ratios"}


def test_every_configuration_takes_the_completion_defaults_from_one_place():
    """The completion settings the configurations share default to :data:`harness.completion.spec.COMPLETION`,
    as the shipped weights are (cpu preset) and as the command line says."""
    from harness.completion.spec import COMPLETION
    from harness.protocols.completeness import CompletenessConfig
    from harness.protocols.follow import FollowConfig
    from harness.protocols.pose import PoseConfig
    from harness.protocols.registration import RegistrationConfig
    from harness.protocols.robustness import RobustnessConfig
    from harness.protocols.shape import ShapeConfig

    assert (COMPLETION.model, COMPLETION.preset, COMPLETION.batch, COMPLETION.template_points) == (
        "vpcnet", "cpu", 32, 1024)
    for cls in (RegistrationConfig, CompletenessConfig, ShapeConfig, PoseConfig, FollowConfig, RobustnessConfig):
        cfg = cls()
        for name in ("model", "preset", "batch", "template_points"):
            if hasattr(cfg, name):
                assert getattr(cfg, name) == getattr(COMPLETION, name), (cls.__name__, name)
    args = build_parser().parse_args(["registration", "--seq", "sim_00", "--out", "o"])
    assert (args.model, args.preset, args.batch) == (COMPLETION.model, COMPLETION.preset, COMPLETION.batch)
