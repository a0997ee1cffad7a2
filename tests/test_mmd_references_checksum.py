"""Issue 33: the MMD reference set is recorded by checksum, built the same whatever the threads, the process or
numpy's CPU dispatch, and a shape summary says whether it is the set the committed results used."""
import hashlib
import json
import os
import subprocess
import sys

import numpy as np

from harness.inputs.references import (
    COMMITTED_REFERENCES,
    MMDReferences,
    procedural_references,
    reference_sentence,
    references_sha256,
)
from harness.metrics.mmd import ReferenceIndex
from tests.test_harness_shape import SEQ, world  # noqa: F401  (the fixture: a one-car tracking drive)

#: references_sha256 of test-split shapes 20,000,002-3 at 256 points, portable build (the first is one whose
#: points differ between numpy's AVX-512 and baseline code). It changes only with the procedural cars, the
#: surface sampling or the FPS; then the default set changes too and COMMITTED_REFERENCES (and results/) must
#: be remade.
SMALL = {"n": 2, "points": 256, "seed_base": 20_000_002}
SMALL_SHA256 = "b058230d7106128e65b273922987caded0dc471373c08920f3463ba31e5fb195"

_SHA_IN_CHILD = ("import os, sys, torch; torch.set_num_threads(int(os.environ['TORCH_THREADS'])); "
                 "from harness.inputs.references import procedural_references, references_sha256; "
                 "print(references_sha256(procedural_references(2, points=256, seed_base=20_000_002, portable=False)))")


def _independent_sha(clouds) -> str:
    h = hashlib.sha256()
    for c in clouds:
        a = np.asarray(c, dtype=np.float32)
        h.update(np.array(a.shape, dtype="<i8").tobytes())
        h.update(a.astype("<f4").tobytes(order="C"))
    return h.hexdigest()


def test_checksum_is_the_sha256_of_the_float32_clouds_with_their_shapes():
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(50, 3)).astype(np.float32), rng.normal(size=(30, 3)).astype(np.float32)]
    want = _independent_sha(clouds)
    assert references_sha256(clouds) == want
    assert MMDReferences(ReferenceIndex(clouds), "two clouds").sha256 == want  # from the index's float64 copies
    assert references_sha256(np.stack([clouds[0], clouds[0]])) == _independent_sha([clouds[0], clouds[0]])
    # order, shape and every bit count
    assert references_sha256(clouds[::-1]) != want
    assert references_sha256([clouds[0][:49], clouds[1]]) != want
    bumped = clouds[0].copy()
    bumped[7, 1] = np.nextafter(bumped[7, 1], np.float32(np.inf))
    assert references_sha256([bumped, clouds[1]]) != want


def test_the_portable_build_is_stable_and_pinned():
    a = procedural_references(**SMALL, cache=False)          # a child process on numpy's baseline code
    assert a.shape == (2, 256, 3) and a.dtype == np.float32
    sha = references_sha256(a)
    assert sha == _independent_sha(a)
    assert sha == SMALL_SHA256, ("the procedural reference shapes changed: rebuild the default set, set "
                                 "COMMITTED_REFERENCES['sha256'] and remake the shape results")
    # the same code in this process twice: the same bits (equal to the portable set where numpy runs its
    # baseline here, which this test does not assume)
    np.testing.assert_array_equal(procedural_references(**SMALL, portable=False),
                                  procedural_references(**SMALL, portable=False))


def test_the_baseline_build_is_the_same_with_one_or_two_threads_in_a_fresh_process():
    from harness.inputs.references import _numpy_targets

    targets, _ = _numpy_targets()
    got = []
    for threads in (1, 2):
        env = {**os.environ, "OMP_NUM_THREADS": str(threads), "TORCH_THREADS": str(threads),
               "NPY_DISABLE_CPU_FEATURES": " ".join(targets)}   # what the portable build's child runs
        env.pop("NPY_ENABLE_CPU_FEATURES", None)
        proc = subprocess.run([sys.executable, "-c", _SHA_IN_CHILD], env=env, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        got.append(proc.stdout.strip().splitlines()[-1])
    assert got == [SMALL_SHA256, SMALL_SHA256]


def test_the_default_set_is_the_one_shape_config_scores_against():
    from harness.protocols.shape import ShapeConfig

    cfg = ShapeConfig()
    assert (COMMITTED_REFERENCES["refs"], COMMITTED_REFERENCES["points"]) == (cfg.mmd_refs, cfg.mmd_points)
    assert len(COMMITTED_REFERENCES["sha256"]) == 64


def test_the_sentence_says_matches_or_differs(monkeypatch):
    import harness.inputs.references as refs_mod

    want = COMMITTED_REFERENCES["sha256"]
    same = {"description": "the default set", "sha256": want, "committed_sha256": want}
    assert reference_sentence(same) == (f"the default set; the reference set matches the one the committed results "
                                        f"used (sha256 {want[:16]})")
    other = {"description": "2 shapes", "sha256": "ab" * 32, "committed_sha256": want}
    text = reference_sentence(other)
    assert "**differs** from the committed results' reference set" in text
    assert f"sha256 abababababababab, expected {want[:16]}" in text and "not comparable with results/" in text
    assert reference_sentence(None, "an old summary's words") == "an old summary's words"  # no record: as before
    assert reference_sentence(None) == "not computed"

    few = MMDReferences(ReferenceIndex(procedural_references(**SMALL, portable=False)), "two shapes")
    assert not few.matches_committed and "**differs**" in few.sentence()
    rec = few.record
    assert rec["sha256"] == few.sha256 and rec["refs"] == 2 and rec["points"] == [256, 256]
    assert rec["committed_sha256"] == want and rec["matches_committed"] is False
    monkeypatch.setitem(refs_mod.COMMITTED_REFERENCES, "sha256", few.sha256)
    assert few.matches_committed and "matches the one the committed results used" in few.sentence()


def test_the_shape_summary_records_the_checksum_and_says_it_differs(world, tmp_path):  # noqa: F811
    from harness.protocols.shape import ShapeConfig, run_shape
    from harness.runs.run_context import RunContext
    from kitti_io.sequences import open_sequence

    rng = np.random.default_rng(4)
    clouds = [world["truth"][rng.choice(len(world["truth"]), 300, replace=False)].astype(np.float32),
              (world["truth"][:200] * 1.05).astype(np.float32)]
    refs = MMDReferences(ReferenceIndex(clouds), "two test references")
    res = run_shape(open_sequence(SEQ, world["root"]), RunContext(tmp_path / "run", progress=False, figures=False),
                    ShapeConfig(models=("template",)), references=refs)
    rec = json.loads((tmp_path / "run" / "summary.json").read_text())["mmd_reference_set"]
    assert rec["sha256"] == _independent_sha(clouds) == res.summary["mmd_reference_set"]["sha256"]
    assert rec["matches_committed"] is False and rec["committed_sha256"] == COMMITTED_REFERENCES["sha256"]
    md = (tmp_path / "run" / "summary.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("- MMD: "))
    assert "two test references" in line and "**differs**" in line and rec["sha256"][:16] in line
