"""The one output-folder guard of every harness command: a folder holds one run, of one command, and
one process writes it at a time.

Every subcommand (registration, ``--compare``, several sequences, completeness, shape, pose,
robustness, tables) enters :func:`run_folder` with its ``--out`` before any work:

- an ``--out`` that is a file, lies under a file, or cannot be written is refused at once;
- a folder that holds another command's run (:func:`found_run`, by its manifest) is refused naming
  that command, and a non-empty folder that holds no run at all is refused too;
- the folder is locked (:func:`kitti_io.runlock.run_lock`, ``<out>/.lock``) while the run works, so a
  second run on the same folder is refused naming the holder's pid; the lock goes at the end, also
  on an error or Ctrl-C. Sub-runs (``--compare`` variants, the sequences of a multi-sequence run) run
  inside the folder their parent locked and take no lock of their own. The lock file records the
  command (``harness registration run``), and a refusal names the holder's command;
- a refusal that voids the run (:class:`VoidRun`, e.g. a completion method whose completions cannot be
  registered) removes what the command added, so the folder is left as it was before it.

The resumable commands then write their settings (those that change results) as a JSON manifest with
:func:`claim_run_folder`: a later run with equal settings continues, one with other settings is refused
with one line listing them. The writers at the end of this module name the file a failed write
(a full disk, no permission) was for, as a one-line :class:`~kitti_io.errors.DataError`.
"""
from __future__ import annotations

import contextlib
import errno
import functools
import inspect
import json
import os
import re
from pathlib import Path

from kitti_io.atomic import atomic_save_npy, atomic_to_csv, atomic_write_json, atomic_write_text
from kitti_io.errors import DataError
from kitti_io.runlock import LOCK_NAME, run_lock

__all__ = ["run_folder", "guarded", "check_run_folder", "check_cache_folder", "found_run", "folder_entries",
           "claim_run_folder", "VoidRun",
           "writing", "write_text", "write_json", "write_csv", "save_npy", "MARKERS", "MULTI_MANIFEST",
           "ROWS_DIR", "rows_stem", "TMP_NAME"]

#: manifest file -> the command whose run it marks (the first one present names a folder's run).
MARKERS = {"compare.json": "registration --compare", "registration.json": "registration",
           "completeness_run.json": "completeness", "completeness.json": "completeness",  # the latter: older runs
           "shape.json": "shape", "pose.json": "pose", "follow.json": "follow", "export_run.json": "export"}
MULTI_MANIFEST = "sequences.json"
ROWS_DIR = ".rows"  # finished models' rows of the multi-model runs (shape, pose): ROWS_DIR/<rows_stem(model)>.csv
SEVERAL = " (several sequences)"
_HELD: set[Path] = set()  # folders this process holds the lock of
TMP_NAME = re.compile(r"^\.(.+)\.\d+\.tmp$")  # kitti_io.atomic's temporary names (group 1: the target)
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM}


def folder_entries(out: Path) -> list[Path]:
    """The entries of folder ``out``, its lock file left out ([] for a missing folder)."""
    return [p for p in out.iterdir() if p.name != LOCK_NAME] if out.is_dir() else []


def _first_line(path: Path) -> str:
    try:
        with open(path) as f:
            return f.readline().strip()
    except (OSError, UnicodeDecodeError):
        return ""


def found_run(out: str | Path) -> str | None:
    """The command whose run folder ``out`` holds, as :func:`run_folder` names it ('registration',
    'registration --compare', 'registration (several sequences)', 'completeness', 'shape', 'pose',
    'robustness', 'tables'); '' for a folder that holds something else; None for a missing or empty
    folder (its lock file does not count)."""
    out = Path(out)
    entries = folder_entries(out)
    if not entries:
        return None
    names = {p.name for p in entries}
    if MULTI_MANIFEST in names:
        try:
            return f"{json.loads((out / MULTI_MANIFEST).read_text())['kind']}{SEVERAL}"
        except (OSError, ValueError, KeyError, TypeError):
            return f"?{SEVERAL}"  # unreadable: claimed by no command
    for name, kind in MARKERS.items():
        if name in names:
            return kind
    if (out / ".models").is_dir() or _first_line(out / "table.md").startswith("# Robustness to missing content"):
        return "robustness"
    if _first_line(out / "README.md") == "# Results tables":
        return "tables"
    return ""


def _refusal(out: Path, kind: str) -> DataError | None:
    """Why ``out`` cannot take a run of ``kind`` (None: it can), without touching it."""
    if out.exists() and not out.is_dir():
        return DataError(out, "output path exists and is not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                return DataError(out, f"cannot create the output folder: {parent} is a file")
            break
    found = found_run(out)
    if found is None or found == kind:
        return None
    if found == "" and kind == "tables" and all(p.is_file() and p.suffix in (".csv", ".md")
                                                for p in folder_entries(out)):
        return None  # the tables of a run cut short before its README
    if found == "":
        return DataError(out,
                         f"output folder is not empty and holds no earlier harness {kind} run; choose another --out")
    if found.startswith("?"):
        return DataError(out / MULTI_MANIFEST, "not a readable multi-sequence manifest; choose another --out")
    return DataError(out, f"output folder holds a harness {found} run, not harness {kind}; choose another --out")


def check_run_folder(out: str | Path, kind: str) -> Path:
    """Refuse ``out`` for a run of ``kind`` (:func:`run_folder`'s checks, no folder made, no lock taken);
    returns it as a Path."""
    out = Path(out)
    refusal = _refusal(out, kind)
    if refusal is not None:
        raise refusal
    return out


def _held(out: Path) -> bool:
    r = out.resolve()
    return any(p in _HELD for p in (r, *r.parents))


@contextlib.contextmanager
def run_folder(out: str | Path, kind: str):
    """Check ``out`` for a run of ``kind``, create it and hold its lock for the block; yields it as a Path.

    Inside a folder this process already holds (a sub-run of ``--compare`` or of several sequences) it
    only checks. Folders it made and left empty (the run failed before writing) are removed again. A
    failed write inside the block that raised a bare OSError (a full disk, no permission) ends as a
    :class:`DataError` naming the file where the error names it, else ``out``.

    Args:
        kind: the command, as :func:`found_run` names it (e.g. 'registration', 'shape (several sequences)').

    Raises:
        DataError: ``out`` is or lies under a file; it holds another command's run or something that is
            no run; it cannot be written; another live process holds its lock (the pid is named).
    """
    out = check_run_folder(out, kind)
    if _held(out):
        yield out
        return
    made = [p for p in (out, *out.parents) if not p.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    try:
        with run_lock(out, f"harness {kind} run"):
            key = out.resolve()
            _HELD.add(key)
            before = _snapshot(out)
            try:
                yield out
            except VoidRun:
                _restore(out, before)  # what the void run added goes; the folder is as it was
                raise
            except OSError as e:
                if e.errno not in _WRITE_ERRNOS:
                    raise
                name = Path(e.filename) if e.filename else None
                if name is not None and TMP_NAME.match(name.name):
                    name = name.with_name(TMP_NAME.match(name.name).group(1))
                raise DataError(name or out, f"cannot write ({e.strerror})") from None
            finally:
                _HELD.discard(key)
    finally:
        for p in made:  # leaf first
            with contextlib.suppress(OSError):
                p.rmdir()  # only when empty


class VoidRun(DataError):
    """A refusal that voids the run that raised it: found after the run began writing its folder, but about
    settings that can never give a result (a completion method whose completions cannot be registered,
    :func:`harness.protocols.registration.run_registration`). :func:`run_folder` removes every file and folder the
    command added to ``out`` (those that were there before stay), so the folder is left as it was before
    the command, and re-raises it: one line, exit code 2. A plain :class:`DataError` keeps what the run
    finished, for a re-run to continue."""


def _snapshot(out: Path) -> set[str]:
    """The relative paths of every file and folder under ``out`` (symlinks not followed)."""
    names: set[str] = set()
    for dirpath, dirnames, filenames in os.walk(out):
        rel = os.path.relpath(dirpath, out)
        names.update(os.path.normpath(os.path.join(rel, n)) for n in (*dirnames, *filenames))
    return names


def _restore(out: Path, before: set[str]) -> None:
    """Remove what was added under ``out`` since :func:`_snapshot` gave ``before`` (files, then the folders
    left empty), deepest first; the lock file is in ``before``."""
    for dirpath, dirnames, filenames in os.walk(out, topdown=False):
        rel = os.path.relpath(dirpath, out)
        for n in filenames:
            if os.path.normpath(os.path.join(rel, n)) not in before:
                with contextlib.suppress(OSError):
                    os.unlink(os.path.join(dirpath, n))
        for n in dirnames:
            if os.path.normpath(os.path.join(rel, n)) not in before:
                with contextlib.suppress(OSError):
                    os.rmdir(os.path.join(dirpath, n))  # only when empty (a symlink is left alone)


def check_cache_folder(cache: str | Path | None) -> Path | None:
    """Refuse a completion cache folder (``--cache``) that cannot be written, before any work: it is a
    file, lies under a file, or it (or, when it does not exist yet, the folder it would be made in) is
    not writable. Nothing is created. Returns it as a Path (None for None: the run folder's own
    ``completions/``, checked with the run folder).

    Raises:
        DataError: one line naming the folder.
    """
    if cache is None:
        return None
    cache = Path(cache)
    if cache.exists() and not cache.is_dir():
        raise DataError(cache, "the completion cache (--cache) exists and is not a folder")
    probe = cache
    if not cache.exists():
        probe = next((p for p in cache.parents if p.exists()), Path("."))
        if not probe.is_dir():
            raise DataError(cache, f"cannot create the completion cache folder (--cache): {probe} is a file")
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "cannot write the completion cache folder (--cache)" if probe == cache else \
            f"cannot create the completion cache folder (--cache) in {probe}"
        raise DataError(cache, f"{what} (Permission denied)")
    return cache


def guarded(kind: str):
    """Decorator: run a ``run_*(…, ctx, …)`` function inside :func:`run_folder` of its ``ctx`` argument's
    folder (a :class:`harness.runs.run_context.RunContext` or a path; an ``out`` argument where the function
    takes one instead; no guard when it is None)."""
    def wrap(fn):
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def run(*args, **kwargs):
            bound = signature.bind(*args, **kwargs).arguments
            out = bound.get("ctx", bound.get("out"))
            out = getattr(out, "out", out)  # a RunContext's folder
            if out is None:
                return fn(*args, **kwargs)
            with run_folder(out, kind):
                return fn(*args, **kwargs)

        return run

    return wrap


def claim_run_folder(out: str | Path, manifest: str, settings: dict, kind: str, make: tuple[str, ...] = ()) -> Path:
    """Create ``out`` (and its subfolders ``make``) or reuse it for a run of ``kind`` with ``settings``;
    write the manifest ``out/manifest``. Returns ``out`` as a Path.

    Raises:
        DataError: as :func:`check_run_folder`; the manifest is unreadable or holds other settings (their
            names are listed); the folder cannot be written.
    """
    out = check_run_folder(out, kind)
    path = out / manifest
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise DataError(path, f"not a readable {kind} manifest; choose another --out") from None
        if old != settings:
            diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
            raise DataError(path, f"holds a run with other settings ({', '.join(diff)}); choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for sub in make:
            (out / sub).mkdir(exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot write the output folder ({e.strerror})") from None
    write_json(path, settings)
    return out


# ------------------------------------------------------------------------------------ writers


@contextlib.contextmanager
def writing(path: str | Path):
    """Turn an OSError inside the block (a full disk, no permission) into a one-line DataError naming ``path``."""
    try:
        yield
    except OSError as e:
        raise DataError(path, f"cannot write ({e.strerror or e})") from None


def write_text(path: str | Path, text: str) -> Path:
    """:func:`kitti_io.atomic.atomic_write_text`, failures as a DataError naming ``path``."""
    with writing(path):
        return atomic_write_text(path, text)


def write_json(path: str | Path, obj) -> Path:
    """:func:`kitti_io.atomic.atomic_write_json` (indent 1, non-JSON values through ``str``), failures named."""
    with writing(path):
        return atomic_write_json(path, obj)


def write_csv(df, path: str | Path) -> Path:
    """:func:`kitti_io.atomic.atomic_to_csv` (no index), failures as a DataError naming ``path``."""
    with writing(path):
        return atomic_to_csv(df, path)


def save_npy(path: str | Path, array) -> Path:
    """:func:`kitti_io.atomic.atomic_save_npy`, failures as a DataError naming ``path``."""
    with writing(path):
        return atomic_save_npy(path, array)


def rows_stem(model: str) -> str:
    """The file stem of a model's rows under :data:`ROWS_DIR`: the name itself (spaces as ``_``) for a plain
    name; for one with other characters (``files:DIR``, ``package.module:factory``) its safe characters
    and 8 hex digits of its sha256, so a path never becomes folders and two names never share a file."""
    import hashlib

    plain = model.replace(" ", "_")
    if re.fullmatch(r"[A-Za-z0-9_.-]+", plain):
        return plain
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", plain).strip("_")[-48:]
    return f"{safe}-{hashlib.sha256(model.encode()).hexdigest()[:8]}"
