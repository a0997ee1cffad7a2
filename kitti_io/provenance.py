"""What every measuring command writes beside its numbers: command, versions, machine, git commit."""
from __future__ import annotations

import hashlib
import os
import platform
import shlex
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from .atomic import atomic_write_text

PACKAGES = ("numpy", "scipy", "torch", "open3d-cpu", "open3d", "pykitti", "pandas", "vpc-harness")


def package_versions(names=PACKAGES) -> dict[str, str]:
    """Installed versions of the named distributions (absent ones left out)."""
    out = {"python": platform.python_version()}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            pass
    return out


def git_commit(repo: Path | None = None) -> str | None:
    """The checkout's commit (with '-dirty' when it has uncommitted changes), or None outside git.

    Changes under ``results/`` do not count: regenerating the committed results rewrites them, and what a
    result must name is the code it was made with."""
    repo = repo or Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results"],
                               cwd=repo, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return rev + ("-dirty" if dirty else "")


def machine() -> dict[str, str | int]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count() or 0, "system": f"{platform.system()} {platform.release()}"}


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed (console-script name rather than the full path of its shim)."""
    argv = list(sys.argv if argv is None else argv)
    if argv and argv[0].endswith(".py"):
        try:
            argv[0] = str(Path(argv[0]).resolve().relative_to(Path.cwd()))
        except ValueError:
            pass
        argv.insert(0, "python")
    elif argv:
        argv[0] = Path(argv[0]).name
    return shlex.join(argv)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def provenance(config: dict | None = None, argv: list[str] | None = None) -> dict:
    """One dict to store beside results: when, command, configuration, versions, machine, commit."""
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": command_line(argv),
        "config": config or {},
        "versions": package_versions(),
        "machine": machine(),
        "git_commit": git_commit(),
    }


def provenance_markdown(prov: dict) -> str:
    """The provenance as a Markdown block for the end of a results file."""
    lines = ["", "## Provenance", "", f"- command: `{prov['command']}`", f"- date: {prov['date']}",
             f"- git commit: {prov['git_commit']}",
             f"- machine: {prov['machine']['cpu']}, {prov['machine']['cores']} cores, {prov['machine']['system']}",
             "- versions: " + ", ".join(f"{k} {v}" for k, v in prov["versions"].items())]
    if prov["config"]:
        lines.append("- config: " + ", ".join(f"{k}={v}" for k, v in prov["config"].items()))
    return "\n".join(lines) + "\n"


def write_report(path: str | Path, lines: list[str], config: dict, argv: list[str] | None = None) -> str:
    """Write a Markdown report (``lines`` plus the provenance block) to ``path``, print it, return it."""
    text = "\n".join(lines) + "\n" + provenance_markdown(provenance(config, argv))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
    print(text)
    return text
