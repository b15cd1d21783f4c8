"""The recipes' CPU threads: each recipe run whole at ``threads=1`` (their default) and
``threads=2`` (torch's own choice on two cores), side by side in one run, on a quiet machine and
beside one busy process (another job on the same two cores, as a user's machine often is).

    MUJOCO_GL=disable python tests/benchmarks/bench_threads.py [--repeats 1]

Each run is the recipe's own command line in a fresh process, short budgets, the recipe's
defaults otherwise: ``train.py`` (EBNN Q-learning, 10 episodes, its default theory), ``td3_ebnn.py``
with ``method=td3`` (TorchRL's TD3) and ``method=ebnn`` (EBNN-TD3 on a small theory trained
beforehand), 1,000 frames each, and ``dqn_ebnn.py`` (1,000 frames). The time is the process's
wall time (imports and setup included: what a user waits for); ``train.py``'s in-run seconds
(``timing.json``, from its first episode) are printed beside it. The ratio is 2 threads over 1:
above 1, the second thread costs time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FRAMES = ["collector.total_frames=1000", "collector.init_random_frames=250"]


def recipes(tmp: Path) -> dict[str, list[str]]:
    """Each recipe's command (without ``threads``), writing under ``tmp``."""
    small_theory = ["ebnn.theory_size=512", "ebnn.theory_steps=500", f"ebnn.theory_dir={tmp / 'theories'}"]
    td3 = ["recipes/td3_ebnn.py", *FRAMES, "logger.eval_iter=1000", "logger.backend=null", "progress=false"]
    train = ["recipes/train.py", "episodes=10", "evaluation.eval_every=5", "logging.rerun=false", "progress=false"]
    dqn = ["recipes/dqn_ebnn.py", "collector.total_frames=1000", "collector.annealing_frames=500",
           "logger.test_interval=1000", "logger.backend=null"]  # fmt: skip
    return {
        "train.py (EBNN, 10 episodes)": train,
        "td3_ebnn.py method=td3": [*td3, "method=td3"],
        "td3_ebnn.py method=ebnn": [*td3, "method=ebnn", *small_theory],
        "dqn_ebnn.py": dqn,
    }


def run(command: list[str], threads: int, out: Path) -> tuple[float, float | None]:
    """Wall seconds of one recipe run at ``threads``, and train.py's in-run seconds."""
    out.mkdir(parents=True)
    where = [f"run_dir={out}"] if command[0] == "recipes/train.py" else []
    args = [sys.executable, *command, f"threads={threads}", *where, f"hydra.run.dir={out}"]
    env = {**os.environ, "MUJOCO_GL": "disable", "RL_LOGGING_LEVEL": "WARNING"}
    env.pop("OMP_NUM_THREADS", None)  # the recipe's own setting decides
    start = time.perf_counter()
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} threads={threads} failed:\n{done.stderr[-3000:]}")
    timing = out / "timing.json"
    return wall, json.loads(timing.read_text())["run"] if timing.exists() else None


def busy() -> subprocess.Popen:
    """Another job on the machine: one process spinning on one core."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        commands = recipes(tmp)
        run(commands["td3_ebnn.py method=ebnn"], 1, tmp / "warm-up")  # trains the small theory, untimed
        print(f"{os.cpu_count()} cores; seconds per run (median of {args.repeats}), 2 threads over 1")
        print(f"{'recipe':32s} {'machine':16s} {'1 thread':>9s} {'2 threads':>10s} {'ratio':>6s}")
        count = 0
        for load in ("quiet", "one busy process"):
            hog = busy() if load != "quiet" else None
            try:
                for name, command in commands.items():
                    times = {1: [], 2: []}
                    for r in range(args.repeats):
                        for threads in (1, 2) if r % 2 == 0 else (2, 1):  # alternated: drift hits both
                            count += 1
                            times[threads].append(run(command, threads, tmp / f"run{count}"))
                    one, two = (statistics.median(w for w, _ in times[t]) for t in (1, 2))
                    inner = ""
                    if times[1][0][1] is not None:
                        a, b = (statistics.median(s for _, s in times[t]) for t in (1, 2))
                        inner = f"   (in-run {a:.1f} s / {b:.1f} s: {b / a:.2f}x)"
                    print(f"{name:32s} {load:16s} {one:9.1f} {two:10.1f} {two / one:5.2f}x{inner}", flush=True)
            finally:
                if hog is not None:
                    hog.kill()


if __name__ == "__main__":
    main()
