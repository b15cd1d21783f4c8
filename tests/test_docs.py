"""Every command the README, docs/ and the results' READMEs give still works as written: its
script exists; a Hydra entry point composes the documented overrides (an unknown key, group or
value fails here, as it would for the reader); a shell script parses; a benchmark compiles.
The commands themselves run, in their quick forms, in test_recipes.py and test_fig4.py."""

from __future__ import annotations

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
