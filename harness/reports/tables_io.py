"""What every table of ``harness tables`` (:mod:`harness.reports.tables`) is made with: the readers of saved runs'
files, the writer of a table (Markdown and CSV side by side) and :class:`TableResult`, what a builder returns.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from kitti_io.atomic import atomic_to_csv, atomic_write_text
from kitti_io.errors import DataError

__all__ = ["TableResult", "read_csv", "read_json", "command", "rel", "write"]


@dataclass
class TableResult:
    """One regenerated table: its key, title, written files, sources and their commands."""

    key: str
    title: str
    table: pd.DataFrame
    files: list[Path] = field(default_factory=list)
    sources: list[tuple[Path, str | None]] = field(default_factory=list)  # (file, command that made it)


def read_csv(path: Path, need: list[str]) -> pd.DataFrame:
    try:
        df = pd.read_csv(path, keep_default_na=False, na_values=[""])
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise DataError(path, f"not a readable CSV ({e.__class__.__name__})") from None
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise DataError(path, f"lacks the column(s) {', '.join(missing)}")
    return df


def read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise DataError(path, "not a readable JSON file") from None


def command(prov: dict | None) -> str | None:
    if not prov:
        return None
    if "command" in prov:
        return prov.get("command")
    return (prov.get("provenance") or {}).get("command")


def rel(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def write(df: pd.DataFrame, out: Path, stem: str, title: str, intro: list[str], digits: int = 3,
          body: str | None = None) -> list[Path]:
    from harness.reports.report import markdown_table

    out.mkdir(parents=True, exist_ok=True)
    csv, md = out / f"{stem}.csv", out / f"{stem}.md"
    atomic_to_csv(df, csv)
    text = [f"# {title}", "", *intro, "", body if body is not None else markdown_table(df, digits), ""]
    atomic_write_text(md, "\n".join(text) + "\n")
    return [md, csv]


def saved_runs(results: Path, find, kind: str, csv_name: str, need: list[str], summary_name: str = "summary.json"):
    """The saved runs of one kind under ``results``: ``find(results)`` gives ``(label, folder)`` pairs;
    returns ``[(label, folder, table, summary)]`` (``folder/csv_name`` read with the columns ``need``,
    ``folder/summary_name`` or None) and the sources ``[(csv path, command)]`` of the tables made from them.

    Raises:
        FileNotFoundError: no such run (named as ``results/<seq>/kind/csv_name``).
    """
    found = find(results)
    if not found:
        raise FileNotFoundError(results / "<seq>" / kind / csv_name)
    runs = []
    for label, folder in found:
        table = read_csv(folder / csv_name, need)
        runs.append((label, folder, table, read_json(folder / summary_name)))
    return runs, [(folder / csv_name, command(summary)) for _, folder, _, summary in runs]

