"""Run the benchmarks and keep what they printed: each script's output goes to
``tests/benchmarks/results/<script>.txt`` (with the command and the date), and docs/benchmarks.md's
block for it (between ``<!-- bench: <script> -->`` and ``<!-- /bench -->``) is that file's text,
so every figure in that doc is a committed script's output; ``tests/test_benchmarks.py`` fails
when the doc and the files drift apart.

    MUJOCO_GL=disable python tests/benchmarks/record.py [bench_env bench_update ...]   # run, record, fill the doc
    python tests/benchmarks/record.py --fill                                            # the doc from the files alone

Run it on a quiet machine: each script's ratios are measured side by side in one run, but a
loaded machine still moves them.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
RESULTS = HERE / "results"
DOC = ROOT / "docs" / "benchmarks.md"
BLOCK = re.compile(r"(<!-- bench: (\w+) -->\n).*?(<!-- /bench -->)", re.S)
ARGS = {"bench_td3": ["--compile"]}  # compiled against compiled beside eager against eager


def run(script: str) -> Path:
    """Runs ``tests/benchmarks/<script>.py`` and writes its output, headed by the command and date."""
    command = [sys.executable, str(HERE / f"{script}.py"), *ARGS.get(script, [])]
    print(f"running {script} ...", flush=True)
    env = {**os.environ, "RL_LOGGING_LEVEL": "WARNING"}  # TorchRL's INFO lines are not the benchmark's output
    out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, check=False, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{script} failed:\n{out.stderr[-3000:]}")
    shown = " ".join(["python", f"tests/benchmarks/{script}.py", *ARGS.get(script, [])])
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{script}.txt"
    path.write_text(f"$ {shown}   # {datetime.date.today().isoformat()}\n{out.stdout.rstrip()}\n")
    return path


def filled(doc: str) -> str:
    """``doc`` with every benchmark block replaced by its committed output (refused if missing)."""

    def block(match: re.Match) -> str:
        path = RESULTS / f"{match.group(2)}.txt"
        if not path.exists():
            raise FileNotFoundError(f"{DOC.name} quotes {match.group(2)}, whose output {path} is not recorded")
        return f"{match.group(1)}```\n{path.read_text().rstrip()}\n```\n{match.group(3)}"

    return BLOCK.sub(block, doc)


def quoted(doc: str) -> list[str]:
    return [m.group(2) for m in BLOCK.finditer(doc)]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scripts", nargs="*", help="benchmarks to run (default: every one the doc quotes)")
    parser.add_argument("--fill", action="store_true", help="only write the doc from the recorded outputs")
    args = parser.parse_args(argv)
    doc = DOC.read_text()
    if not args.fill:
        for script in args.scripts or quoted(doc):
            run(script)
    DOC.write_text(filled(doc))
    print(f"wrote {DOC.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
