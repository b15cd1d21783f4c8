"""The real-valued-action tasks' domain theories: one :class:`StateActionModel` per
task and training size, where it lives (a hash of task and settings), loading one (trained
first when missing), and their Fig. 3c (held-out error against training size).

    python -m recipes.continuous_theories --task navigation --sizes 64 256 1024 4096 16384 --out recipes/results
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import time
from pathlib import Path

from ebnn_rl import StateActionModel
from ebnn_rl.io import atomic_write
from envs.navigation import ANGLE_DIMS
from envs.transitions import CONTINUOUS_TASKS, collect_continuous_transitions
from recipes.outputs import pyplot, save_figure

HELD_OUT = 2000  # transitions of the held-out stream, for the errors only


def default_dir() -> Path:
    """Where the TD3 recipe looks for its theories (``ebnn.theory_dir``'s default):
    ``$EBNN_CACHE/continuous_theories``, else ``~/.cache/ebnn_rl/continuous_theories``."""
    return Path(os.environ.get("EBNN_CACHE", Path.home() / ".cache" / "ebnn_rl")) / "continuous_theories"


def theory_path(theory_dir, task: str, size: int, hidden, steps: int, prior: float, frame_skip: int = 1) -> Path:
    """``<dir>/<task>_<size>_<hash>.pt``, the hash over the task and the training settings."""
    settings = {
        "task": task,
        "size": int(size),
        "hidden": [int(h) for h in hidden],
        "steps": int(steps),
        "prior": float(prior),
    }
    if frame_skip != 1:  # the theories of one control step keep their files
        settings["frame_skip"] = int(frame_skip)
    digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    return Path(theory_dir) / f"{task}_{size}_{digest}.pt"


def load_theory(
    theory_dir, task: str, size: int, hidden, steps: int, prior: float, frame_skip: int = 1
) -> StateActionModel:
    """The theory trained on ``size`` transitions of ``task`` (each ``frame_skip`` control steps
    of one action), trained (and saved) first when missing; its held-out errors in
    ``metadata["held_out"]``."""
    if task not in CONTINUOUS_TASKS:
        raise ValueError(f"task must be one of {CONTINUOUS_TASKS}, got {task!r}")
    path = theory_path(theory_dir, task, size, hidden, steps, prior, frame_skip)
    if path.exists():
        return StateActionModel.load(path)
    print(f"training the {task} theory of {size} transitions (once; cached at {path})", flush=True)
    start = time.perf_counter()
    model = StateActionModel(4, 2, [int(h) for h in hidden], angle_dims=ANGLE_DIMS if task == "navigation" else ())
    data = collect_continuous_transitions(int(size), task=task, frame_skip=frame_skip)
    model.fit(data, steps=int(steps), prior=float(prior))
    model.metadata.update(task=task, size=int(size), steps=int(steps), prior=float(prior), frame_skip=int(frame_skip),
                          held_out=model.evaluate(held_out(task, frame_skip)),
                          fit_seconds=time.perf_counter() - start)  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return model


def held_out(task: str, frame_skip: int = 1):
    return collect_continuous_transitions(HELD_OUT, stream="held_out", task=task, frame_skip=frame_skip)


def write_fig3c(task: str, models: list[StateActionModel], out) -> tuple[Path, Path]:
    """``continuous_fig3c_<task>.csv`` / ``.png``: held-out squared errors against training size."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [{"transitions": m.metadata["size"], "state_error": m.metadata["held_out"]["state"],
             "reward_error": m.metadata["held_out"]["reward"]} for m in models]  # fmt: skip
    skip = models[0].metadata.get("frame_skip", 1)
    name = task if skip == 1 else f"{task}_frame_skip_{skip}"
    csv_path, png_path = out / f"continuous_fig3c_{name}.csv", out / f"continuous_fig3c_{name}.png"
    with atomic_write(csv_path, newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    sizes = [r["transitions"] for r in rows]
    ax.loglog(sizes, [r["state_error"] for r in rows], "o-", label="next state (mean sq. error per entry)")
    ax.loglog(sizes, [max(r["reward_error"], 1e-12) for r in rows], "s-", label="reward (mean sq. error)")
    ax.set_xlabel("training transitions")
    ax.set_ylabel(f"held-out error ({HELD_OUT} transitions)")
    ax.set_title(f"{task}{'' if skip == 1 else f', frame skip {skip}'}: the theory M(s, a) against its data",
                 **({} if skip == 1 else {"fontsize": 9}))  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, png_path)
    return csv_path, png_path


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=CONTINUOUS_TASKS, default="navigation")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024, 4096, 16384])
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--prior", type=float, default=1.0)
    parser.add_argument("--frame-skip", type=int, default=1, help="point_mass: control steps per action")
    parser.add_argument("--dir", default=None, help="default: where td3_ebnn.py looks (EBNN_CACHE honoured)")
    parser.add_argument("--out", default="recipes/results")
    args = parser.parse_args(argv)
    args.dir = args.dir or default_dir()
    models = [load_theory(args.dir, args.task, n, args.hidden, args.steps, args.prior, args.frame_skip)
              for n in sorted(args.sizes)]  # fmt: skip
    for m in models:
        print(f"{args.task} {m.metadata['size']:>6}: state {m.metadata['held_out']['state']:.2e}, "
              f"reward {m.metadata['held_out']['reward']:.2e}, {m.metadata['fit_seconds']:.0f} s")  # fmt: skip
    print("wrote", *write_fig3c(args.task, models, args.out))


if __name__ == "__main__":
    main()
