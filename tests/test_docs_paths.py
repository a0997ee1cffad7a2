"""Every repository path and module that the README and docs/*.md name exists (issue 32, step 7).

Checked in README.md and every docs/*.md:

- relative links ``[text](target#anchor)``: the target exists (relative to the document), and an anchor into
  a Markdown file (or ``#anchor`` into the document itself) is one of its headings;
- repository paths (``harness/...``, ``kitti_io/...``, ``vpcnet/...``, ``scripts/...``, ``results/...``,
  ``docs/...``, ``tests/...``, ``bench/...``), in backticks, links or plain text: the path exists. Braces
  (``{gt,estimated}``) are expanded, ``<placeholder>`` and ``sim_0N``-style segments match any name, a
  segment in capitals (``DIR``, ``N_be_cpu.pt``) is a placeholder and ends the check, and a ``*`` pattern
  is not checked. ``file.py:name`` must define ``name``; a line number (``file.py:12``) is refused, since it
  goes stale with the next edit (docs/design.md had five such, all stale);
- bare module files in backticks (``errors.py``, ``sim/vehicles.py``, as docs/design.md lists them per
  package): a file of that name exists in the checkout, unless it is another project's (``OUTSIDE``);
- dotted names in backticks (``kitti_io.sequences.open_sequence``): the module exists, and the first name
  after it is defined or imported there.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from .conftest import REPO

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
TOP = ("harness", "kitti_io", "vpcnet", "scripts", "results", "docs", "tests", "bench")
#: files of other projects that the docs name (PCN's scripts)
OUTSIDE = {"kitti_registration.py", "process_kitti_raw.py", "kitti_util/process_kitti_raw.py"}
PACKAGES = ("harness", "kitti_io", "vpcnet")

_PATH = re.compile(r"(?<![\w./-])((?:%s)/(?:\{[^{}\s]*\}|[^\s`'\"()\[\],;|#{}])*)" % "|".join(TOP))
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_SPAN = re.compile(r"`([^`\n]+)`")
_PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9]*(_|$)")  # DIR, RUN, SEQ, N_be_cpu.pt
_NUMBERED = re.compile(r"(?<=_)0*N+(?=\b|_|$)")  # sim_0N, city_NN, tracking_NNNN


def _ids(paths):
    return [p.relative_to(REPO).as_posix() for p in paths]


def _expand_braces(text: str) -> list[str]:
    m = re.search(r"\{([^{}]*)\}", text)
    if not m:
        return [text]
    return [y for alt in m.group(1).split(",") for y in _expand_braces(text[:m.start()] + alt + text[m.end():])]


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    s = heading.strip().lower().replace("`", "")
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", text, flags=re.M)}


def _defines(source: str, name: str) -> bool:
    return bool(re.search(rf"^\s*(?:async\s+def|def|class)\s+{name}\b|^\s*{name}\s*[:=]|^\s*(?:from\s+\S+\s+)?"
                          rf"import\b[^\n]*\b{name}\b|\(\s*[^)]*\b{name}\b[^)]*\)|^\s+{name},", source, flags=re.M))


def _check_repo_path(token: str) -> str | None:
    """None when ``token`` (a repository path as written) exists, else why not."""
    token = token.rstrip(".:")
    attr = None
    if re.search(r"\.\w+:[\w,-]+$", token):
        token, attr = token.rsplit(":", 1)
    if "*" in token:
        return None
    misses = []
    for path in _expand_braces(token):
        parts = []
        for seg in path.strip("/").split("/"):
            if seg in ("", "...") or _PLACEHOLDER.match(seg):
                break
            parts.append(_NUMBERED.sub("*", re.sub(r"<[^>]*>", "*", seg)))
        pattern = "/".join(parts)
        hits = sorted(REPO.glob(pattern)) if "*" in pattern else [REPO / pattern] if (REPO / pattern).exists() else []
        if not hits:
            misses.append(f"{path}: no such path")
        elif attr is not None and hits[0].is_file():
            src = hits[0].read_text()
            if re.fullmatch(r"[\d,-]+", attr):
                misses.append(f"{path}:{attr}: a line number goes stale with the next edit; name the function")
            elif not _defines(src, attr):
                misses.append(f"{path}:{attr}: not defined there")
    return "; ".join(misses) or None


def _check_module(dotted: str) -> str | None:
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        base = REPO.joinpath(*parts[:k])
        module = base.with_suffix(".py") if base.with_suffix(".py").is_file() else base / "__init__.py"
        if module.is_file():
            break
    else:
        return f"{dotted}: no such module"
    rest = parts[k:]
    if rest and not _defines(module.read_text(), rest[0]):
        return f"{dotted}: {module.relative_to(REPO).as_posix()} defines no {rest[0]}"
    return None


def doc_misses(md: Path) -> list[str]:
    text = md.read_text()
    misses = []
    for target in _LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        full = (md.parent / path).resolve() if path else md
        if not full.exists():
            misses.append(f"link {target}: no such file")
        elif anchor and full.suffix == ".md" and anchor not in _anchors(full):
            misses.append(f"link {target}: no heading with that anchor")
    for token in set(_PATH.findall(text)):
        why = _check_repo_path(token)
        if why:
            misses.append(why)
    for span in _SPAN.findall(text):
        for word in re.split(r"[\s,;()=\[\]]+", span):
            word = word.strip(".:'\"")
            if re.fullmatch(r"[\w/]+\.(?:py|sh)", word) and not word.startswith(TOP) and word not in OUTSIDE:
                if not any(REPO.glob(f"**/{word}")):
                    misses.append(f"{word}: no such file in the checkout")
            elif re.fullmatch(r"(?:%s)(?:\.\w+)+" % "|".join(PACKAGES), word):
                why = _check_module(word)
                if why:
                    misses.append(why)
    return sorted(set(misses))


@pytest.mark.parametrize("md", DOCS, ids=_ids(DOCS))
def test_every_path_and_module_the_docs_name_exists(md):
    assert doc_misses(md) == []


def test_the_checks_find_what_is_missing(tmp_path):
    """The checker itself: a missing path, module, name, line and anchor are found; placeholders are not."""
    doc = tmp_path / "doc.md"
    doc.write_text("\n".join([
        "# Title", "",
        "`harness/no_such_module.py`, `harness/protocols/registration.py:no_such_function`, "
        "`harness/protocols/icp.py:12`,",
        "`kitti_io.sequences.no_such_name`, `vpcnet.no_such_module`, `no_such_file.py`,",
        "[x](no_such.md), [y](#title), [z](doc.md#no-such-heading),",
        "`results/<seq>/registration/`, `results/tracking_0000/registration/{gt,estimated}`, `results/**/x/`,",
        "`vpcnet@results/DIR/weights.pt`, `harness/protocols/registration.py:run_registration`, `kitti_io.boxes.Box`,",
        "`kitti_registration.py`, results/sim_0N/registration,",
    ]))
    misses = doc_misses(doc)
    for part in ("no_such_module.py", "no_such_function", "icp.py:12", "no_such_name", "vpcnet.no_such_module",
                 "no_such_file.py", "no_such.md", "no-such-heading"):
        assert sum(part in m for m in misses) == 1, (part, misses)
    assert len(misses) == 8, misses
