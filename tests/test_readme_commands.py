"""The README's commands work as written (issue "Nothing lost, nothing silent", section 3).

Every command line of the code blocks of the README and of the docs its sections moved to (``DOCS``) that
starts with one of the project's CLIs (after any ``NAME=value`` environment words) is
(1) parsed by that CLI's own parser, after the README's placeholders (DIR, ROOT, S, [optional] parts,
``a | b`` alternatives) are filled in, so an option that the README shows and the CLI lacks fails here;
(2) checked not to write into the committed ``results/`` (users' runs go to a folder of their own;
regenerating results is ``scripts/regenerate_results.sh``); and (3) for the commands on the real
sample, run for real on a few frames into a temporary folder ("short variants"), checking exit code 0.
"""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from .conftest import REPO

README = REPO / "README.md"
#: the README and the docs that hold the commands moved out of it (issue 32), in this order
DOCS = (README, *(REPO / "docs" / f"{name}.md" for name in ("data", "simulator", "operations", "results", "training")))
CLIS = ("kitti-io", "harness", "vpcnet")
_ENV_WORD = re.compile(r"^[A-Z_][A-Z0-9_]*=\S*$")


def command_lines(path: Path = README) -> list[str]:
    """Command lines of ``path``'s fenced code blocks that call one of the CLIs (continuations joined,
    trailing ``# comments`` and leading ``NAME=value`` environment words removed)."""
    out, fenced, buf = [], False, ""
    for line in path.read_text().splitlines():
        if line.strip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            continue
        line = buf + line
        if line.rstrip().endswith("\\"):
            buf = line.rstrip()[:-1] + " "
            continue
        buf = ""
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line.startswith("torchrun "):
            line = line[line.index(" -m vpcnet.cli ") + len(" -m vpcnet.cli "):]
            line = "vpcnet " + line
        words = line.split(" ")
        while words and _ENV_WORD.match(words[0]):  # "PYTHONPATH=scripts harness ...": the command after it
            words = words[1:]
        line = " ".join(words)
        if words and words[0] in CLIS:
            out.append(line)
    return out


def readme_command_lines() -> list[str]:
    """The README's own command lines (:func:`command_lines` of README.md)."""
    return command_lines(README)


def _fill(line: str, tmp: Path) -> list[list[str]]:
    """The argv lists a README line stands for: placeholders filled, ``[--opt X]`` kept, ``a | b`` split."""
    if " ... " in line:  # a fragment ("harness registration ... --icp yaw"): the options only
        head, rest = line.split(" ... ", 1)
        line = f"{head} --seq sim_00 {rest}" + ("" if "--out" in rest else " --out DIR")
    alternatives = [line]
    if " | " in line:
        left, right = line.split(" | ", 1)
        cmd = " ".join(left.split(" ")[:2])
        alternatives = [left + ("" if "--out" in left else " --out DIR"), f"{cmd} --seq sim_00 {right}"]
    argvs = []
    for alt in alternatives:
        alt = alt.replace("[", "").replace("]", "")
        words = shlex.split(alt)
        subst = {"DIR": str(tmp / "out"), "ROOT": str(tmp / "root"), "S": "sim_00", "SEQ": "sim_00",
                 "HOST:29500": "localhost:29500"}
        argvs.append([subst.get(w, w) for w in words])
    return argvs


def _parser(cli: str):
    if cli == "kitti-io":
        from kitti_io.cli import build_parser
    elif cli == "harness":
        from harness.cli import build_parser
    else:
        from vpcnet.cli import build_parser
    return build_parser()


#: (file, command line) of every document in DOCS
COMMANDS = [(path.relative_to(REPO).as_posix(), line) for path in DOCS for line in command_lines(path)]
LINES = [line for _, line in COMMANDS]
IDS = [f"{name}: {line}" for name, line in COMMANDS]
#: command lines checked before the README was cut to its commands (issue 32: 37 in the README); never fewer
FEWEST_LINES = 37


def test_the_readme_shows_commands_of_every_cli():
    assert {line.split(" ")[0] for line in readme_command_lines()} == set(CLIS)
    assert {line.split(" ")[0] for line in LINES} == set(CLIS)
    assert len(LINES) >= FEWEST_LINES


def _subcommands(cli: str) -> list[str]:
    import argparse

    parser = _parser(cli)
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return list(sub.choices)


def test_the_readme_is_read_in_ten_minutes():
    """Issue 32: at most 250 lines; the two commands (the demo first), the venv activation, the sequence
    names, the KITTI root and the leak caveat in the first 60; every subcommand of every CLI in its table."""
    text = README.read_text()
    lines = text.splitlines()
    assert len(lines) <= 250, len(lines)
    head = "\n".join(lines[:60])
    assert 0 <= head.index("make demo") < head.index("make test")
    assert "source .venv/bin/activate" in head
    for name in ("sim_00", "tracking_0000", "2011_09_26_drive_0005", "`object`", "--kitti-root", "KITTI_ROOT",
                 "--box-source detected", "still baseline"):
        assert name in head, name
    for cli in CLIS:
        for sub in _subcommands(cli):
            assert f"| `{cli} {sub}` |" in text, f"{cli} {sub} is not in the README's table of commands"


@pytest.mark.parametrize("line", LINES, ids=IDS)
def test_every_readme_command_parses(line, tmp_path):
    for argv in _fill(line, tmp_path):
        parser = _parser(argv[0])
        try:
            parser.parse_args(argv[1:])
        except SystemExit as e:  # argparse exits 2 on an unknown option or a bad value
            pytest.fail(f"README command does not parse ({e.code}): {line}")


@pytest.mark.parametrize("line", LINES, ids=IDS)
def test_no_readme_command_writes_into_the_committed_results(line, tmp_path):
    """Users' runs go to folders of their own: no README command writes into results/ or the shipped weights."""
    for argv in _fill(line, tmp_path):
        ns = _parser(argv[0]).parse_args(argv[1:])
        out = getattr(ns, "out", None) or getattr(ns, "output", None)
        if out is None and argv[:2] == ["harness", "tables"]:
            pytest.fail("`harness tables` without --out: the README must not regenerate the committed tables")
        if out is not None:
            for tracked in ("results/", "vpcnet/weights/"):
                assert not Path(out).as_posix().startswith(tracked), f"writes into {tracked}: {line}"


# ------------------------------------------------------------------ the real-sample commands, run for real

SHORT = {  # short variants: a few frames (and no MMD) so the whole walk-through takes about a minute
    ("harness", "registration"): ["--frames", "109-112"],
    ("harness", "completeness"): ["--frames", "109-112"],
    ("harness", "shape"): ["--frames", "109-111", "--no-mmd"],
    ("harness", "pose"): ["--frames", "109-111"],
    ("harness", "follow"): ["--frames", "109-110", "--model", "pcn,template_fit"],
}


def _real_sample_lines() -> list[str]:
    return [line for line in LINES if "--seq tracking_0000" in line and "../shared/data/kitti" in line
            and " ... " not in line]


def test_the_real_sample_commands_run_as_written(kitti_sample, tmp_path, monkeypatch):
    """Each command of the README and its docs on the real sample, in order, into a temporary folder: exit
    code 0."""
    import numpy as np
    import pandas as pd

    from kitti_io.boxes import Box
    from kitti_io.canonical import to_canonical
    from kitti_io.pointio import read_points, write_points

    monkeypatch.setenv("VPC_PROGRESS_SECONDS", "600")
    lines = _real_sample_lines()
    assert len(lines) >= 10  # as many as before the README was cut (issue 32)
    assert any(line.startswith("kitti-io extract") for line in lines)
    assert any(line.startswith("harness registration") for line in lines)
    crops_dir = None
    for i, line in enumerate(lines):
        argv = [w.replace("../shared/data/kitti", str(kitti_sample)) for w in _fill(line, tmp_path / f"c{i}")[0]]
        argv = [str(tmp_path / f"c{i}" / "out") if w in ("/tmp/x",) else w for w in argv]
        if "--out" in argv:
            argv[argv.index("--out") + 1] = str(tmp_path / f"c{i}" / "out")
        argv += SHORT.get(tuple(argv[:2]), [])
        main = _main(argv[0])
        assert main(argv[1:]) == 0, line
        if argv[:2] == ["kitti-io", "extract"]:
            crops_dir = Path(argv[argv.index("--out") + 1])
    # vpcnet complete, both README forms, on an extracted crop: in sensor coordinates with its box, and
    # in the canonical frame.
    assert crops_dir is not None
    crops = pd.read_csv(crops_dir / "crops.csv")
    row = crops[crops.num_points >= 50].iloc[0]
    pcd = crops_dir / "crops" / f"{int(row.frame):06d}_{int(row.track_id)}.pcd"
    box = Box.from_center(np.array([row.cx, row.cy, row.cz]), row.l, row.w, row.h, row.yaw)
    canon = tmp_path / "car.pcd"
    write_points(canon, to_canonical(read_points(pcd)[:, :3], box))
    vpc = _main("vpcnet")
    for line in (x for x in LINES if x.startswith("vpcnet complete")):
        argv = shlex.split(line)
        src, dst = (canon, tmp_path / "out.ply") if "--box" not in argv else (pcd, tmp_path / "out.pcd")
        argv[2:4] = [str(src), str(dst)]
        if "--box" in argv:
            argv[argv.index("--box") + 1] = ",".join(f"{v:.9f}"
                                                     for v in (row.cx, row.cy, row.cz, row.l, row.w, row.h, row.yaw))
        assert vpc(argv[1:]) == 0, line
        assert len(read_points(dst)) == 1024


def _main(cli: str):
    if cli == "kitti-io":
        from kitti_io.cli import main
    elif cli == "harness":
        from harness.cli import main
    else:
        from vpcnet.cli import main
    return main


def test_the_tables_command_runs_as_written_on_the_committed_results(tmp_path, capsys):
    """`harness tables` as the README shows it (with --out moved to a temporary folder) rebuilds every
    table from the committed results/ of a fresh clone: exit code 0 and no table skipped."""
    (line,) = [x for x in LINES if x.startswith("harness tables")]
    argv = _fill(line, tmp_path)[0]
    argv[argv.index("--out") + 1] = str(tmp_path / "tables")
    assert _main("harness")(argv[1:]) == 0
    assert " 0 skipped" in capsys.readouterr().out
    assert (tmp_path / "tables" / "agreement.md").is_file() and (tmp_path / "tables" / "pose.md").is_file()


def readme_python_blocks() -> list[str]:
    """The README's fenced ``python`` code blocks."""
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_python_example_runs_as_written(kitti_sample, tmp_path, monkeypatch, capsys):
    """The Python example on the real sample (its paths moved to the sample and a temporary folder) prints
    the same mean as the summary of the run it made, and that run equals the CLI's."""
    import json

    from harness.cli import main

    (block,) = readme_python_blocks()
    monkeypatch.setenv("VPC_PROGRESS_SECONDS", "600")
    code = block.replace('"../shared/data/kitti"', repr(str(kitti_sample))).replace('"runs/reg"',
                                                                                     repr(str(tmp_path / "py")))
    assert code != block
    exec(compile(code, "README.md", "exec"), {})
    printed = float(capsys.readouterr().out.strip().splitlines()[-1])
    summary = json.loads((tmp_path / "py" / "summary.json").read_text())
    assert printed == summary["errors"]["complete"]["rot_err"]["mean"]
    assert main(["registration", "--seq", "tracking_0000", "--kitti-root", str(kitti_sample), "--frames", "109-118",
                 "--model", "template", "--icp-method", "point-to-plane", "--no-figures", "--quiet",
                 "--out", str(tmp_path / "cli")]) == 0
    assert (tmp_path / "cli" / "pairs.csv").read_bytes() == (tmp_path / "py" / "pairs.csv").read_bytes()
