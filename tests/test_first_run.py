"""The first run the README shows is the committed one (recipes/results/first_run/): the lines it
quotes are what that run printed, what it printed is what its metrics.csv and timing.json hold,
and every figure typed in the README and the folder's own README comes from those files
(editing one by hand, or rerunning without recommitting, fails here)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

from recipes.run import files as F

ROOT = Path(__file__).resolve().parents[1]
FIRST = ROOT / "recipes" / "results" / "first_run"


def printed(name: str) -> dict:
    """A committed run's end: its result line, its time line and its process wall seconds."""
    lines = (FIRST / name).read_text().splitlines()
    result = next(x for x in lines if x.startswith("local_quadratic,"))
    time_line = next(x for x in lines if x.startswith("time: "))
    wall = float(re.search(r"process wall time ([\d.]+) s", "\n".join(lines)).group(1))
    return {"result": result, "time": time_line, "wall": wall}


def test_what_the_run_printed_is_what_its_files_hold():
    run = printed("output.txt")
    last = list(csv.DictReader(open(FIRST / "metrics.csv")))[-1]
    success, episode, steps = float(last["success_rate"]), int(last["episode"]), int(last["env_steps"])
    assert f"success {success:.2f} after {episode} episodes, {steps} steps, " in run["result"]
    assert run["time"] == F.time_line(json.loads((FIRST / "timing.json").read_text()))


def test_the_readme_quotes_the_committed_run():
    readme = (ROOT / "README.md").read_text()
    run, busy = printed("output.txt"), printed("output_busy.txt")
    assert run["result"].replace("run directory DIR", "run directory outputs/train/<date>_<time>") in readme
    assert run["time"] in readme
    assert f"About {run['wall']:.0f} s wall on 2 quiet cores, {busy['wall']:.0f} s beside two busy processes" in readme


def test_the_folders_readme_figures_are_the_runs():
    text = " ".join((FIRST / "README.md").read_text().split())
    seconds = json.loads((FIRST / "timing.json").read_text())
    last = list(csv.DictReader(open(FIRST / "metrics.csv")))[-1]
    busy = printed("output_busy.txt")
    busy_run = float(re.search(r"then ([\d.]+) s:", busy["time"]).group(1))
    expected = [
        f"{float(last['success_rate']):.2f} at episode {last['episode']}",
        f"setup {seconds['setup']:.1f} (env, theory loaded, learner), then {seconds['run']:.1f} from the first episode",
        f"evaluation {seconds['evaluate']:.1f}, replay {seconds['replay']:.1f}, collection {seconds['collect']:.1f}, "
        f"explanation {seconds['explain']:.1f}",
        f"{printed('output.txt')['wall']:.1f} s wall",
        f"took {busy['wall']:.1f} s wall ({busy_run:.1f} s in-run)",
    ]
    for figure in expected:
        assert figure in text, f"recipes/results/first_run/README.md lacks {figure!r}"
