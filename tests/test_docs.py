"""Every command the README, docs/ and the results' READMEs give still works as written: its
script exists; a Hydra entry point composes the documented overrides (an unknown key, group or
value fails here, as it would for the reader); a shell script parses; a benchmark compiles.
The commands themselves run, in their quick forms, in test_recipes.py and test_fig4.py."""

from __future__ import annotations

import functools
import py_compile
import re
import shlex
import subprocess
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
DOCS = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "recipes" / "results").rglob("README.md")),
]
COMMAND = re.compile(r"\b(python|bash)\s+((?:recipes|tests)/[\w/.-]+\.(?:py|sh))([^`\n#|]*)")
PLACEHOLDER = re.compile(r"\.\.\.|<|\$|=X$|=S$|=DIR$|^\[")


def documented() -> list[tuple[str, str, list[str]]]:
    found = {}
    for doc in DOCS:
        for match in COMMAND.finditer(doc.read_text()):
            tool, script, rest = match.groups()
            try:
                args = shlex.split(rest.split(" && ")[0])
            except ValueError:  # a command broken across lines: its script is still checked
                args = []
            found.setdefault((tool, script, tuple(args)), doc.relative_to(ROOT).as_posix())
    return [
        (f"{where}: {tool} {script} {' '.join(args)}".strip(), script, list(args))
        for (tool, script, args), where in found.items()
    ]


COMMANDS = documented()


def test_the_docs_give_commands():
    scripts = {script for _, script, _ in COMMANDS}
    assert {"recipes/train.py", "recipes/studies/fig4/study.sh", "recipes/studies/fig4/report.py"} <= scripts


def overrides(args: list[str]) -> list[str]:
    """The documented overrides as one job would get them: a sweep's first value, no placeholders."""
    out = []
    for arg in args:
        if arg == "-m" or "=" not in arg or PLACEHOLDER.search(arg) or arg.startswith("hydra."):
            continue
        key, value = arg.split("=", 1)
        if value.startswith("range("):  # range(stop) starts at 0, range(start, stop[, step]) at start
            bounds = value[len("range(") : -1].split(",")
            value = "0" if len(bounds) == 1 else bounds[0].strip()
        elif "," in value and not value.startswith(("[", "{")):
            value = value.split(",")[0]
        out.append(f"{key}={value}")
    return out


@pytest.mark.parametrize("label, script, args", COMMANDS, ids=[c[0] for c in COMMANDS])
def test_a_documented_command_still_works(label, script, args):
    path = ROOT / script
    assert path.exists(), f"{label}: {script} does not exist"
    if path.suffix == ".sh":
        out = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return
    py_compile.compile(str(path), doraise=True)
    source = path.read_text()
    entry = re.search(r'@hydra\.main\(config_path="([^"]+)", config_name="([^"]+)"', source)
    if entry is None:
        return  # argparse benchmarks and tuned.py: compiled above, run by their own tests
    config_dir = (path.parent / entry.group(1)).resolve()
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        compose(entry.group(2), overrides=overrides(args))


FIG3C_ROWS = {  # docs/theories.md's table row -> recipes/results/fig3c.csv's column
    "prior chosen": "prior", "state error": "state_error", "reward error": "reward_error",
    "mean ‖J − I‖": "jacobian_deviation", "mean ‖ρ‖": "reward_gradient_norm",
}  # fmt: skip


def _table_rows(text: str) -> list[list[str]]:
    """Every markdown table row of ``text``, as its stripped cells."""
    rows = (x.strip() for x in text.splitlines() if x.strip().startswith("|"))
    return [[c.strip() for c in x.strip("|").split("|")] for x in rows]


def _places(typed: str) -> int:
    return len(typed.split(".")[1]) if "." in typed else 0


def test_the_theories_table_is_the_committed_fig3c():
    # each typed figure is the committed value rounded to the places it is typed with
    import csv

    table = {r[0]: r[1:] for r in _table_rows((ROOT / "docs" / "theories.md").read_text())}
    with open(ROOT / "recipes" / "results" / "fig3c.csv") as f:
        rows = list(csv.DictReader(f))
    assert table["examples / action"] == [r["examples_per_action"] for r in rows]
    assert set(FIG3C_ROWS) <= set(table)
    for name, column in FIG3C_ROWS.items():
        for typed, row in zip(table[name], rows, strict=True):
            assert abs(round(float(row[column]), _places(typed)) - float(typed)) < 1e-12, (
                f"docs/theories.md: {name} at {row['examples_per_action']} typed {typed}, fig3c.csv {row[column]}"
            )


HEADLINES = {  # docs/study.md's seeds table: row label -> the headline it quotes
    "0-9 (the study: `headline.md`)": "headline.md",
    "10-29 (never used: `unseen_seeds/headline.md`)": "unseen_seeds/headline.md",
    "0-29 (`unseen_seeds/pooled/headline.md`)": "unseen_seeds/pooled/headline.md",
}


def test_the_studys_seeds_table_quotes_the_committed_headlines():
    plain = [[c.replace("**", "") for c in r] for r in _table_rows((ROOT / "docs" / "study.md").read_text())]
    doc = {row[0]: row[1:] for row in plain}
    for label, name in HEADLINES.items():
        rows = _table_rows((ROOT / "recipes" / "results" / name).read_text())
        header = rows[0]
        (line,) = [dict(zip(header, r, strict=True)) for r in rows[2:] if r[0] == "local_quadratic"]
        difference = line["area difference"]
        expected = [difference if difference.startswith("-") else f"+{difference}", line["ratio"],
                    line["ratio, first evaluation"]]  # fmt: skip
        assert doc[label] == expected, f"docs/study.md's row {label!r} differs from recipes/results/{name}"


TUNING_ROWS = {  # docs/study.md's protocol table: row -> the tuning section of recipes/results/summary.md
    "local quadratic, shared": "local_quadratic, weighting=none",
    "local quadratic, EBNN": "local_quadratic, weighting=lob",
    "neural, shared": "mlp, weighting=none",
    "neural, EBNN": "mlp, weighting=lob",
}


def test_the_studys_protocol_table_quotes_the_committed_tuning():
    # each row's scores, in grid order, and the bold one is the setting the tuning kept
    sections = (ROOT / "recipes" / "results" / "summary.md").read_text().split("\n### ")[1:]
    doc = {r[0]: r[1] for r in _table_rows((ROOT / "docs" / "study.md").read_text()) if r[0] in TUNING_ROWS}
    assert set(doc) == set(TUNING_ROWS)
    for row, heading in TUNING_ROWS.items():
        (section,) = [s for s in sections if s.startswith(heading + ":")]
        header, _, *body = _table_rows(section)
        scores = [r[header.index("mean validation success")] for r in body]
        kept = [r[header.index("kept")] == "yes" for r in body]
        typed = re.findall(r"(\*\*)?(\d\.\d{3})\b", doc[row].split(": ", 1)[1])
        assert [v for _, v in typed] == scores, f"docs/study.md's {row!r} scores differ from summary.md's {heading}"
        assert [bold == "**" for bold, _ in typed] == kept, f"docs/study.md's {row!r} bolds another setting"


INTERVAL = re.compile(r"([+\-−]?\d+(?:\.\d+)?) \[([+\-−]?\d+(?:\.\d+)?), ([+\-−]?\d+(?:\.\d+)?)\]")


def _intervals(text: str) -> list[tuple[str, str, str]]:
    """Every ``x [lo, hi]`` in ``text``, with the typographic minus and the plus sign dropped."""
    found = INTERVAL.finditer(text.replace("**", ""))
    return [tuple(v.replace("−", "-").lstrip("+") for v in m.groups()) for m in found]


@functools.cache
def _committed_intervals() -> frozenset[tuple[float, float, float]]:
    reports = (ROOT / "recipes" / "results").rglob("*.md")
    return frozenset(tuple(float(v) for v in t) for p in reports for t in _intervals(p.read_text()))


@pytest.mark.parametrize("doc", sorted(p.name for p in (ROOT / "docs").glob("*.md")))
def test_every_interval_the_docs_give_is_in_the_committed_results(doc):
    # an estimate with its interval is a result: the report that wrote it is committed under
    # recipes/results/ (the docs may round it, to within half a unit of the last place typed)
    def found(typed: tuple[str, str, str]) -> bool:
        half = [0.5 * 10.0 ** -_places(v) + 1e-9 for v in typed]
        return any(all(abs(r - float(v)) <= h for r, v, h in zip(row, typed, half)) for row in _committed_intervals())

    missing = [t for t in _intervals((ROOT / "docs" / doc).read_text()) if not found(t)]
    assert not missing, f"docs/{doc} quotes intervals no committed result holds: {missing}"


def _tuning_scores(report: Path, heading: str) -> tuple[list[str], list[str], str]:
    """The settings, their scores in grid order and the kept setting of one ``### heading: ...`` table."""
    (section,) = [s for s in report.read_text().split("\n### ")[1:] if s.startswith(heading + ":")]
    header, _, *body = _table_rows(section)
    (kept,) = [r[0] for r in body if r[header.index("kept")] == "yes"]
    return [r[0] for r in body], [r[header.index("mean validation success")] for r in body], kept


def test_the_curvature_docs_quote_the_committed_tuning_and_clock():
    # docs/curvature.md's figures outside its interval table: the tuning scores (curvature's and
    # slopes only's, same protocol), the kept settings and the study's wall time
    doc = " ".join((ROOT / "docs" / "curvature.md").read_text().split())
    results = ROOT / "recipes" / "results"
    settings, scores, kept = _tuning_scores(results / "curvature.md", "local_quadratic, weighting=lob")
    assert f"six values of `curvature_coef` ({settings[0]} to {settings[-1]})" in doc
    assert f"scored between {min(scores)} and {max(scores)} on the validation starts" in doc
    assert f"the one kept ({kept}) is the grid's low edge" in doc and kept == settings[0]
    _, slopes, _ = _tuning_scores(results / "summary.md", "local_quadratic, weighting=lob")
    assert f"which scored {max(slopes)} under the same protocol" in doc
    settings, scores, kept = _tuning_scores(results / "curvature.md", "mlp, weighting=lob")
    assert f"The neural Q kept {kept} of {' / '.join(settings)} ({', '.join(scores)}), where slopes only scored" in doc
    _, slopes, _ = _tuning_scores(results / "summary.md", "mlp, weighting=lob")
    assert f"where slopes only scored {max(slopes)}" in doc
    rows = {(r[0], r[1]): r for r in _table_rows((results / "curvature.md").read_text())}
    (censored,) = re.findall(r"\((\d+) censored\)", rows[("mlp", "510")][9])
    assert f"where {censored} of its {rows[('mlp', '510')][2].split(',')[0]} curvature runs never reached 80%" in doc
    lines = [line.split(" ", 2)[1:] for line in (results / "curvature_study_clock.txt").read_text().splitlines()]

    def at(step: str) -> int:  # seconds of the day the study's clock line for ``step`` was printed
        (clock,) = [t for t, text in lines if text.split(":")[0] == step]
        return sum(int(x) * f for x, f in zip(clock.split(":"), (3600, 60, 1)))

    total, tuning = at("done") - at("tuning"), at("reporting sweep") - at("tuning")
    runs = at("report") - at("reporting sweep")
    assert f"The study took {total // 60} min {total % 60} s on 2 cores" in doc
    assert f"(tuning {tuning // 60} min, the 110 runs {runs // 60} min" in doc
