"""The simulator split by what it models (issue 15): old import paths, the import graph, and simulation as
an explicit step that the readers never take themselves."""
import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from kitti_io.errors import DataError

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("facade, homes", [
    ("vehicles", ("vehicle_params", "vehicle_mesh", "vehicles")),
    ("scanners", ("scene", "hdl64e", "depth_camera")),
])
def test_old_import_paths_re_export_the_split_modules(facade, homes):
    import importlib

    old = importlib.import_module(f"kitti_io.sim.{facade}")
    for name in old.__all__:
        obj = getattr(old, name)
        defined = [h for h in homes if name in getattr(importlib.import_module(f"kitti_io.sim.{h}"), "__all__", ())]
        assert defined, f"{facade}.{name} is defined in none of {homes}"
        assert getattr(importlib.import_module(f"kitti_io.sim.{defined[0]}"), name) is obj


def _kitti_io_import_edges() -> set[tuple[str, str]]:
    """(importer, imported) among kitti_io modules, top-level and deferred imports alike (TYPE_CHECKING
    blocks left out); importing ``a.b.c`` also imports the packages ``a.b``."""
    mods = {}
    for f in (REPO / "kitti_io").rglob("*.py"):
        parts = f.relative_to(REPO).with_suffix("").parts
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    edges = set()
    for name, f in mods.items():
        tree = ast.parse(f.read_text())
        skip = {id(n) for b in ast.walk(tree) if isinstance(b, ast.If) and "TYPE_CHECKING" in ast.unparse(b.test)
                for n in ast.walk(b)}
        pkg = name if f.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(tree):
            if id(node) in skip or not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                while t.count(".") >= 1:
                    if t in mods and t != name and not name.startswith(t + "."):
                        edges.add((name, t))
                    t = t.rsplit(".", 1)[0]
    return edges


def test_readers_do_not_import_the_simulator_and_the_graph_has_no_cycle():
    edges = _kitti_io_import_edges()
    assert not [e for e in edges if e[0] == "kitti_io.sequences" and e[1].startswith("kitti_io.sim")]
    assert ("kitti_io.sim.cache", "kitti_io.sequences") in edges  # the simulator depends on the readers
    adj: dict[str, set[str]] = {}
    for a, b in edges:
        adj.setdefault(a, set()).add(b)
    # Depth-first search for a back edge.
    state: dict[str, int] = {}

    def cycle_from(v, path):
        state[v] = 1
        for w in sorted(adj.get(v, ())):
            if state.get(w) == 1:
                return path + [v, w]
            if w not in state and (c := cycle_from(w, path + [v])):
                return c
        state[v] = 2
        return None

    for v in sorted(adj):
        if v not in state:
            assert cycle_from(v, []) is None


def test_opening_a_sequence_imports_no_simulator(tmp_path):
    code = "\n".join([
        "import json, sys",
        "from kitti_io.errors import DataError",
        "from kitti_io.sequences import open_sequence, parse_sequence",
        "parse_sequence('sim_03')",
        "try:",
        "    open_sequence('sim_03')",
        "except DataError as e:",
        "    err = str(e)",
        "print(json.dumps([err, sorted(m for m in sys.modules if m.startswith('kitti_io.sim'))]))"])
    env = {"VPC_SIM_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, check=True)
    err, sim_modules = json.loads(out.stdout)
    assert sim_modules == []
    assert "does not hold sim_03" in err and "kitti-io simulate --seq sim_03" in err
    assert not (tmp_path / "cache").exists()


def test_simulation_is_an_explicit_step(tmp_path, monkeypatch, capsys):
    """open_sequence refuses a sim drive missing from the cache; kitti-io info makes it on first use (one
    note line), then it is only read; make_sim hands open_sequence the function that makes it."""
    import kitti_io.sim.cache as cache_mod
    from kitti_io.cli import main
    from kitti_io.sequences import open_sequence
    from kitti_io.sim import ensure_sim_drive

    cache = tmp_path / "cache"
    monkeypatch.setenv("VPC_SIM_CACHE", str(cache))
    monkeypatch.setattr(cache_mod, "SIM_DEFAULT_FRAMES", 1)  # one scan keeps the test short
    with pytest.raises(DataError, match=r"does not hold sim_05; make it with `kitti-io simulate --seq sim_05`"):
        open_sequence("sim_05")
    assert not cache.exists()
    with pytest.raises(DataError, match="not a simulated drive"):
        ensure_sim_drive("tracking_0000")

    assert main(["info", "--seq", "sim_05", "--json"]) == 0
    out, err = capsys.readouterr()
    assert err.splitlines() == [f"note: simulating sim_05 into {cache} (first use, about "
                                f"{cache_mod.SIM_MINUTES} min, ~{cache_mod.SIM_MEGABYTES} MB)"]
    assert json.loads(out)["frames_with_scans"] == 1
    assert main(["info", "--seq", "sim_05", "--json"]) == 0
    assert capsys.readouterr().err == ""  # made: only read now
    assert open_sequence("sim_05").frames == [0]
    assert ensure_sim_drive("sim_05") == cache and capsys.readouterr().err == ""
    calls = []
    drive = open_sequence("sim_05", make_sim=lambda name: calls.append(name) or ensure_sim_drive(name))
    assert calls == ["sim_05"] and drive.frames == [0]
    # A root given: read from it, never made there.
    with pytest.raises(DataError, match="raw drive not found"):
        open_sequence("sim_05", tmp_path, make_sim=ensure_sim_drive)
