"""`--model NAME+fit` (harness.completion.methods.FittedMethod): a model's completions fitted to the crop's
points inside the box. Checked on a crop whose truth is known: the template car itself, turned and shifted
inside its box and seen from a sensor at the origin."""
import numpy as np
import pytest

from harness.completion.completer import is_known_model, make_completer
from kitti_io.boxes import Box
from kitti_io.canonical import from_canonical

BOX = Box(x=12.0, y=3.0, z=-0.9, l=4.2, w=1.8, h=1.5, yaw=0.3)


def _turned_crop(turn_deg: float, shift: float) -> np.ndarray:
    """The placed template turned by ``turn_deg`` about the box's vertical axis and moved ``shift`` m along
    the box's length, keeping the points on the side that faces the sensor at the origin."""
    from harness.completion.pose_refine import move_about
    from harness.completion.template import place_template

    tm = make_completer("template")
    placed = place_template(BOX, tm.method.template)
    along = np.array([np.cos(BOX.yaw), np.sin(BOX.yaw), 0.0])
    moved = move_about(placed, BOX.center, np.deg2rad(turn_deg), shift * along)
    facing = (moved - BOX.center)[:, :2] @ (-BOX.center[:2] / np.linalg.norm(BOX.center[:2])) > 0.0
    return moved[facing]


def test_fit_names_are_known_only_over_known_models():
    assert is_known_model("pcn+fit") and is_known_model("pcn@w.pt+fit") and is_known_model("template+fit")
    assert not is_known_model("nope+fit") and not is_known_model("+fit")
    assert make_completer("template+fit").name == "template+fit"
    assert make_completer("template+fit").fingerprint != make_completer("template_fit").fingerprint


def test_template_plus_fit_is_template_fit():
    """The wrapper applied to the fixed template gives template_fit's completions exactly."""
    crop = _turned_crop(6.0, 0.1)
    a = make_completer("template+fit").complete([(crop, BOX)])[0]
    b = make_completer("template_fit").complete([(crop, BOX)])[0]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("turn_deg, shift", [(8.0, 0.0), (-6.0, 0.15)])
def test_the_fitted_completion_follows_the_points(turn_deg, shift):
    """The template turned by a known yaw and shifted inside its box: the fit finds the turn to 1 deg and the
    shift to 3 cm, and the fitted completion lies on the turned car (mean nearest distance under 2 cm)."""
    from scipy.spatial import cKDTree

    from harness.completion.methods import FittedMethod, fit_to_points
    from harness.completion.template import place_template

    crop = _turned_crop(turn_deg, shift)
    method = FittedMethod(make_completer("template"))
    placed = place_template(BOX, method.base.method.template)
    fitted, info = fit_to_points(crop, placed, BOX, method.params, method.scales)
    assert info["scale"] == 1.0
    assert np.rad2deg(info["theta"]) == pytest.approx(turn_deg, abs=1.0)
    along = np.array([np.cos(BOX.yaw), np.sin(BOX.yaw)])
    assert float(np.asarray(info["t"])[:2] @ along) == pytest.approx(shift, abs=0.03)
    assert cKDTree(fitted).query(crop)[0].mean() < 0.02
    out = method.complete_crops([(crop, BOX)])[0]  # canonical frame of the box
    np.testing.assert_allclose(from_canonical(out, BOX), fitted, atol=1e-9)


def test_too_few_points_keep_the_base_completion():
    from harness.completion.methods import FittedMethod

    method = FittedMethod(make_completer("template"))
    few = _turned_crop(8.0, 0.0)[: method.params.min_align_points - 1]
    base = make_completer("template").complete([(few, BOX)])[0]
    np.testing.assert_allclose(from_canonical(method.complete_crops([(few, BOX)])[0], BOX), base, atol=1e-9)


def test_align_keeps_the_completions_heading_and_fit_may_turn_it():
    """``+align`` searches the same yaw starts as ``+fit`` without their 180-deg turns: its fitted yaw stays
    within the largest start offset plus what ICP turns, whatever the points; and on a crop turned by a known
    8 deg it finds the turn as ``+fit`` does."""
    from harness.completion.methods import ALIGN_SUFFIX, FittedMethod, fit_to_points
    from harness.completion.template import place_template

    assert is_known_model("pcn+align") and is_known_model("pcn@w.pt+align") and not is_known_model("+align")
    a = make_completer("template" + ALIGN_SUFFIX)
    f = make_completer("template+fit")
    assert a.name == "template+align" and a.fingerprint != f.fingerprint
    keep = FittedMethod(make_completer("template"), keep_heading=True)
    assert list(keep.params.starts_deg()) == [-10.0, -5.0, 0.0, 5.0, 10.0]
    assert list(FittedMethod(make_completer("template")).params.starts_deg())[5:] == [170.0, 175.0, 180.0,
                                                                                      185.0, 190.0]
    placed = place_template(BOX, keep.base.method.template)
    crop = _turned_crop(8.0, 0.0)
    _, info = fit_to_points(crop, placed, BOX, keep.params, keep.scales)
    assert np.rad2deg(info["theta"]) == pytest.approx(8.0, abs=1.0)
    # the car turned round inside its box: +align may not turn the completion round with it
    turned = _turned_crop(180.0, 0.0)
    _, info = fit_to_points(turned, placed, BOX, keep.params, keep.scales)
    assert abs(np.rad2deg(np.arctan2(np.sin(info["theta"]), np.cos(info["theta"])))) < 60.0


def test_refit_box_hand_worked():
    from harness.completion.methods import refit_box

    b = Box(x=10.0, y=2.0, z=-1.6, l=4.0, w=2.0, h=1.5, yaw=3.1)
    r = refit_box(b, {"scale": 1.1, "theta": 0.1, "t": [0.2, -0.1, 0.0]})
    # centre (10, 2, -0.85) + t; sizes x1.1 about it (h 1.65: bottom -0.85 - 0.825); yaw 3.2 wrapped to 3.2 - 2 pi
    np.testing.assert_allclose([r.x, r.y, r.z, r.l, r.w, r.h, r.yaw],
                               [10.2, 1.9, -1.675, 4.4, 2.2, 1.65, 3.2 - 2 * np.pi], atol=1e-12)
    same = refit_box(b, {"scale": 1.0, "theta": 0.0, "t": [0.0, 0.0, 0.0]})
    np.testing.assert_allclose(same.as_array(), b.as_array(), atol=1e-12)


def test_template_plus_rebox_is_template_fit():
    """The template stretched into the re-fitted box is the fitted template itself (two routes to one cloud)."""
    assert is_known_model("pcn+rebox") and is_known_model("pcn@w.pt+rebox") and not is_known_model("nope+rebox")
    crop = _turned_crop(-7.0, 0.12)
    a = make_completer("template+rebox").complete([(crop, BOX)])[0]
    b = make_completer("template_fit").complete([(crop, BOX)])[0]
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert make_completer("template+rebox").fingerprint not in (make_completer("template_fit").fingerprint,
                                                                make_completer("template+fit").fingerprint)


def test_a_network_completes_in_the_refitted_box(monkeypatch):
    """A network + rebox: the network is handed the crop in the box turned and shifted by the fit (the truth's
    turn to 1 deg, its shift to 3 cm), and its completion comes back in the given box's canonical frame."""
    from harness.completion.methods import ReboxMethod

    crop = _turned_crop(8.0, 0.1)
    base = make_completer("template")
    seen = []
    real = base.complete
    monkeypatch.setattr(base, "complete", lambda crops: seen.extend(crops) or real(crops))
    method = ReboxMethod(base)
    out = method.complete_crops([(crop, BOX)])[0]
    (_, box2), = seen
    assert np.rad2deg(box2.yaw - BOX.yaw) == pytest.approx(8.0, abs=1.0)
    along = np.array([np.cos(BOX.yaw), np.sin(BOX.yaw)])
    assert float((box2.center - BOX.center)[:2] @ along) == pytest.approx(0.1, abs=0.03)
    np.testing.assert_allclose(from_canonical(out, BOX), real([(crop, box2)])[0], atol=1e-9)
