"""The committed results are current and indexed, and nothing a user reads (README, docs, results,
the code's docstrings and the configs' comments) holds a machine's path, a tracker number or a
lab-notebook word: the history lives in CHANGELOG.md alone."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "recipes" / "results"
RUN_FOLDERS = ("runs", "tune")  # a study's committed run folders, described by its README

# a machine's path; a tracker number; the words of a diary (what happened when, to whom)
FORBIDDEN = {
    "a machine path": re.compile(r"(?<![\w.<])/(?:tmp|work|home|root|Users|var/folders)/"),
    "a tracker number": re.compile(r"\bissues? #?\d+|\bsession \d+|(?<![\w/])#\d{2,}\b", re.IGNORECASE),
    "a diary word": re.compile(
        r"\b(?:this|last|previous|next|first|second|earlier|later|one) round\b|\bround's\b|\brounds' runs\b"
        r"|\bthis session\b|\bnot found here\b|\blost with the machine\b|\btoday's main\b",
        re.IGNORECASE,
    ),
}


def user_facing() -> list[Path]:
    """README, docs, every results text file (run folders' own logs aside), the library's, the
    recipes' and the env's Python, the configs."""
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for path in sorted(RESULTS.rglob("*")):
        rel = path.relative_to(RESULTS).parts
        if path.is_file() and path.suffix in (".md", ".csv", ".yaml") and not set(rel[:-1]) & set(RUN_FOLDERS):
            files.append(path)
    for folder in ("ebnn_rl", "recipes", "envs"):
        files += [p for p in sorted((ROOT / folder).rglob("*.py")) if "results" not in p.parts]
    files += sorted((ROOT / "recipes" / "config").rglob("*.yaml"))
    files += sorted((ROOT / "recipes" / "studies").rglob("*.sh"))
    return files


@pytest.mark.parametrize("kind", FORBIDDEN)
def test_nothing_a_user_reads_holds(kind):
    pattern, hits = FORBIDDEN[kind], []
    for path in user_facing():
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:120]}")
    assert not hits, f"{len(hits)} lines hold {kind} (history goes to CHANGELOG.md):\n" + "\n".join(hits[:40])


def test_the_run_folders_hold_no_machine_paths():
    hits = [p for p in RESULTS.rglob("*") if p.is_file() and p.suffix in (".yaml", ".log", ".csv")
            and FORBIDDEN["a machine path"].search(p.read_text(errors="replace"))]  # fmt: skip
    assert not hits, [str(p.relative_to(ROOT)) for p in hits[:10]]
    assert not list(RESULTS.rglob("hydra.yaml")), "Hydra's hydra.yaml holds the machine's absolute paths"


def test_every_result_is_indexed():
    index = (RESULTS / "README.md").read_text()
    named = set(re.findall(r"`([^`\s]+)`", index))
    missing = []
    for path in sorted(RESULTS.iterdir()):
        if path.name == "README.md":
            continue
        name = f"{path.name}/" if path.is_dir() else path.name
        if path.is_dir():
            found = any(n == name or n.startswith(name) for n in named)
        else:
            found = name in named or any(_braced(n, name) for n in named)
        if not found:
            missing.append(name)
    assert not missing, f"recipes/results/README.md does not say what these are: {missing}"


def _braced(pattern: str, name: str) -> bool:
    """Whether ``name`` is one of the names a ``stem.{csv,png}``-style pattern spells."""
    m = re.fullmatch(r"(.*)\{([^}]*)\}(.*)", pattern)
    return bool(m) and name in {m.group(1) + ext + m.group(3) for ext in m.group(2).split(",")}
