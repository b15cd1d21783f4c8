"""What a tuning step keeps, written into the config file it tunes, and the committed tuning
tables read back.

Each tuning step writes the setting it keeps into the config file that holds it
(:func:`write_kept`): the reported condition is then the config a user names, with no overrides
to remember. The reports commit every setting tried as a markdown table (``| key ... | runs |
mean ... | kept |``); :func:`committed_tables` reads them back, and the test of record composes
each table's condition and compares its defaults with the kept row.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "recipes" / "config"
CONTINUOUS_CONFIG = CONFIG / "td3"

# ------------------------------------------------------------------------------ writing


def set_value(path: Path, key: str, value) -> bool:
    """Sets the dotted ``key`` of the YAML file ``path`` to ``value`` in place: only that line's
    value changes, its comment and every other line stay (``OmegaConf.save`` would drop the
    file's comments). A missing key is appended under its parents. Returns whether the file
    changed; the result is read back and checked."""
    lines = path.read_text().splitlines()
    parts = key.split(".")
    text = _scalar(value)
    stack: list[tuple[int, str]] = []  # (indent, name) of the mappings open above the line
    deepest = (0, -1)  # (parts matched, line index of the last one)
    for i, line in enumerate(lines):
        match = re.match(r"^(\s*)([A-Za-z_][\w-]*):(\s*)(.*)$", line)
        if not match or line.lstrip().startswith("#"):
            continue
        indent = len(match.group(1))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        here = [name for _, name in stack] + [match.group(2)]
        if here == parts[: len(here)] and len(here) > deepest[0]:
            deepest = (len(here), i)
        if here == parts:
            rest = match.group(4)
            comment = re.search(r"(\s+#.*)$", rest)
            new = f"{match.group(1)}{parts[-1]}:{match.group(3) or ' '}{text}{comment.group(1) if comment else ''}"
            if new == line:
                return False
            lines[i] = new
            break
        stack.append((indent, match.group(2)))
    else:  # not there: append it under its deepest existing parent
        found, at = deepest
        indent = 0 if found == 0 else len(lines[at]) - len(lines[at].lstrip()) + 2
        block = [" " * (indent + 2 * j) + f"{name}:" for j, name in enumerate(parts[found:-1])]
        block.append(" " * (indent + 2 * len(parts[found:-1])) + f"{parts[-1]}: {text}")
        where = len(lines) if found == 0 else _end_of_block(lines, at)
        lines[where:where] = block
    path.write_text("\n".join(lines) + "\n")
    loaded = yaml.safe_load(path.read_text()) or {}
    for name in parts:
        loaded = loaded[name]
    if loaded != value:
        raise AssertionError(f"{path}: {key} reads back as {loaded!r}, not {value!r}")
    return True


def _scalar(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def _end_of_block(lines: list[str], at: int) -> int:
    indent = len(lines[at]) - len(lines[at].lstrip())
    end = at + 1
    while end < len(lines) and (not lines[end].strip() or len(lines[end]) - len(lines[end].lstrip()) > indent):
        end += 1
    while end > at + 1 and not lines[end - 1].strip():
        end -= 1
    return end


def config_file(key: str, choices: dict, primary: Path) -> tuple[Path, str]:
    """The file and the key within it that hold the composed dotted ``key``: a key under a config
    group (``planner.rollouts`` with ``planner: dyna`` chosen) is that group file's
    (``planner/dyna.yaml``, ``rollouts``); any other key is the ``primary`` file's."""
    group, _, rest = key.partition(".")
    if rest and group in choices and choices[group] is not None:
        return primary.parent / group / f"{choices[group]}.yaml", rest
    return primary, key


def write_kept(kept: dict, choices: dict, primary: Path) -> list[str]:
    """Writes each kept ``{dotted key: value}`` into the file that holds it (:func:`config_file`);
    returns ``file: key = value`` for the ones that changed."""
    changed = []
    for key, value in kept.items():
        path, inner = config_file(key, choices, primary)
        if set_value(path, inner, value):
            changed.append(f"{path.relative_to(primary.parent)}: {inner} = {_scalar(value)}")
    return changed


# ------------------------------------------------------------------------------ reading


@dataclass
class Table:
    """One committed tuning table: the report it is in, the lines naming it, the tuned keys and
    the kept row's values."""

    report: Path
    section: str  # the ``##`` heading above it
    caption: str  # the line naming the learner or method above it
    keys: list[str]
    kept: dict
    scores: dict  # every setting's score, by its values in ``keys``' order


def parse_tables(path: Path) -> list[Table]:
    """Every table of ``path`` whose last column is ``kept``, with the row marked ``yes``."""
    tables, section, caption = [], "", ""
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## "):
            section = line[3:].strip()
        elif line.strip() and not line.startswith("|"):
            caption = line.lstrip("# ").strip()
        if line.startswith("|") and line.rstrip().endswith("| kept |"):
            header = [c.strip() for c in line.strip().strip("|").split("|")]
            keys = header[: header.index("runs")]
            i += 2  # the |---| row
            kept, scores = None, {}
            while i < len(lines) and lines[i].startswith("|"):
                cells = [c.strip() for c in lines[i].strip().strip("|").split("|")]
                values = tuple(yaml.safe_load(v) for v in cells[: len(keys)])
                scores[values] = float(cells[-2])
                if cells[-1] == "yes":
                    kept = dict(zip(keys, values))
                i += 1
            if kept is None:
                raise ValueError(f"{path}: the table under {caption!r} marks no row kept")
            tables.append(Table(path, section, caption, keys, kept, scores))
            continue
        i += 1
    return tables


def discrete_condition(table: Table) -> tuple[Path, str, list[str]]:
    """``train.yaml``'s condition a Fig. 4 or model-based tuning table tuned: its learner (the
    caption ``learner, weighting=W: ...``) and the groups its sweep file overrides
    (``## Tuning: <sweep>``; the sweeps it extends included)."""
    learner = table.caption.split(",")[0].strip()
    sweep = re.search(r"Tuning: (?:.*/)?(tune_\w+)", table.section)
    groups = sweep_groups(sweep.group(1)) if sweep else {}
    return CONFIG, "train", [f"learner={learner}", *(f"{g}={c}" for g, c in groups.items() if g != "learner")]


def sweep_groups(name: str) -> dict:
    """``{group: option}`` that ``sweep/<name>.yaml`` overrides, with those of the sweeps it extends."""
    groups: dict = {}
    for entry in yaml.safe_load((CONFIG / "sweep" / f"{name}.yaml").read_text()).get("defaults", []):
        if isinstance(entry, str) and entry != "_self_":
            groups.update(sweep_groups(entry))
        elif isinstance(entry, dict):
            for group, choice in entry.items():
                group = group.removeprefix("override ").strip("/")
                if group != "hydra/launcher":
                    groups[group] = choice
    return groups


def curvature_condition(table: Table) -> tuple[Path, str, list[str]]:
    """The condition a curvature tuning table tuned: its learner's curvature option
    (``learner=local_quadratic_curvature``, ``learner=mlp_curvature``)."""
    return CONFIG, "train", [f"learner={table.caption.split(',')[0].strip()}_curvature"]


METHODS = {"optim": "td3", "ebnn": "ebnn", "dyna": "dyna", "mage": "mage"}


def continuous_condition(task: str):
    """The TD3 recipe's ``task=... method=...`` a continuous tuning table tuned: the method from
    its keys' group (``optim.lr``: TD3's own, inherited by the others)."""

    def condition(table: Table) -> tuple[Path, str, list[str]]:
        return CONTINUOUS_CONFIG, "td3_ebnn", [f"task={task}", f"method={METHODS[table.keys[0].split('.')[0]]}"]

    return condition


RESULTS = ROOT / "recipes" / "results"
# Every committed report with tuning tables, and how its tables name the condition they tuned.
REPORTS = {
    RESULTS / "summary.md": discrete_condition,
    RESULTS / "model_based_tuning.md": discrete_condition,
    RESULTS / "curvature.md": curvature_condition,
    RESULTS / "continuous" / "continuous.md": continuous_condition("navigation"),
    RESULTS / "continuous_point_mass" / "continuous.md": continuous_condition("point_mass"),
}


def committed_tables() -> list[tuple[Table, tuple[Path, str, list[str]]]]:
    """Every committed tuning table with the condition (config folder, name, overrides) it tuned."""
    return [(table, condition(table)) for report, condition in REPORTS.items() for table in parse_tables(report)]
