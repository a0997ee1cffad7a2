"""scripts/corrector_turns.py against correctors whose answers are known: one that says every box is right leaves
the applied turn as the residual (modulo 180 deg), one that always says 30 deg undoes exactly the 30-deg turn."""
import json

import numpy as np
import pandas as pd
import pytest

import corrector_turns

pytestmark = pytest.mark.usefixtures("tiny_canon_partials")


def test_known_answers(tmp_path, constant_corrector):
    constant_corrector(tmp_path / "zero.pt", (0.0, 1.0, np.zeros(3)))
    constant_corrector(tmp_path / "thirty.pt", (np.radians(30.0), 1.0, np.zeros(3)))
    assert corrector_turns.main(["--box-net", f"zero={tmp_path / 'zero.pt'}", "--box-net",
                                 f"thirty={tmp_path / 'thirty.pt'}", "--turns", "0,30,100,200", "--samples", "4",
                                 "--out", str(tmp_path / "out")]) == 0
    rows = pd.read_csv(tmp_path / "out/per_partial.csv")
    zero, thirty = rows[rows.corrector == "zero"], rows[rows.corrector == "thirty"]
    # residual modulo 180: 0, 30, 80 (100 -> -80), 20 (200 -> 20); turned round: 100 and 200 are beyond 90 mod 360
    for turn, res, rnd in ((0, 0, False), (30, 30, False), (100, 80, True), (200, 20, True)):
        z = zero[zero.turn_deg == turn]
        np.testing.assert_allclose(z.residual_deg, res, atol=1e-4)
        assert (z.turned_round == rnd).all() and len(z) == 4
    np.testing.assert_allclose(thirty[thirty.turn_deg == 30].residual_deg, 0.0, atol=1e-4)
    np.testing.assert_allclose(thirty[thirty.turn_deg == 100].residual_deg, 70.0, atol=1e-4)
    table = json.loads((tmp_path / "out/table.json").read_text())["table"]
    got = {(r["corrector"], r["turn_deg"]): r["undone"] for r in table}
    assert got[("zero", 0.0)] == 1.0 and got[("zero", 30.0)] == 0.0 and got[("thirty", 30.0)] == 1.0
