"""The task's domain theories: where they live (a hash of task and settings), how one is
trained from the recipe's settings, loading one (shipped, cached, or trained first), Fig. 3c.
``recipes/pretrain_theories.py`` is the entry point.

The nine theories of the default settings on the default task ship with the package
(``recipes/shipped_theories/<hash>/``, a few kilobytes each, written by ``pretrain_theories.py``
and checked against training from scratch by the tests): a first run loads one instead of
training it. Any other setting or task trains its theory once and caches it in ``theory.dir``."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import time
from pathlib import Path

from ebnn_rl import models as models_lib
from ebnn_rl.io import atomic_write
from ebnn_rl.models import ActionModels, explanation_size
from envs.navigation import ANGLE_DIMS, NUM_ACTIONS, OBS_DIM, task_config
from envs.transitions import collect_transitions
from recipes.outputs import pyplot, save_figure

SHIPPED = Path(__file__).parent / "shipped_theories"

# The settings that make a theory what it is: a theory trained under other ones is another file.
TRAINING_KEYS = (
    "hidden", "steps", "batch_size", "lr", "priors", "folds", "selection_steps", "selection_batch_size", "seed",
)  # fmt: skip


def theory_path(theory_cfg, size: int, task: dict) -> Path:
    """``<dir>/<hash>/theory_<size>.pt``, the hash over the task and the theory's training
    settings: theories of different tasks or settings never collide, and changing a setting
    never silently loads a theory trained under the old one."""
    settings = {k: _plain(theory_cfg.get(k)) for k in TRAINING_KEYS}
    blob = json.dumps({"task": task_config(**task), "theory": settings}, sort_keys=True)
    return Path(theory_cfg.dir) / hashlib.sha1(blob.encode()).hexdigest()[:10] / f"theory_{size}.pt"


def existing_theory(path: Path) -> Path | None:
    """Where the theory of cache ``path`` already is: the cache itself, else the package's
    shipped copy (the same hash and file name), else ``None``."""
    shipped = SHIPPED / path.parent.name / path.name
    return next((p for p in (path, shipped) if p.exists()), None)


def _plain(value):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def train_theories(theory_cfg, task: dict, sizes, *, overwrite: bool = False, progress: bool = False) -> list[dict]:
    """Trains (or reuses) the theories of ``sizes`` on nested draws of one seeded pool of
    transitions, evaluates each on one held-out set, and returns a row per size."""
    sizes = sorted(int(n) for n in sizes)
    if not sizes or sizes[0] <= 0:
        raise ValueError(f"theory sizes must be positive integers, got {sizes}")
    pool = None
    held_out = collect_transitions(theory_cfg.held_out_per_action, theory_cfg.seed, stream="held_out", **task)
    rows = []
    from tqdm.auto import tqdm

    for size in tqdm(sizes, desc="domain theories", disable=not progress):
        path = theory_path(theory_cfg, size, task)
        found = None if overwrite else existing_theory(path)
        if found is not None:
            models = ActionModels.load(found, obs_dim=OBS_DIM, num_actions=NUM_ACTIONS, task=task_config(**task))
        else:
            if pool is None:
                pool = collect_transitions(sizes[-1], theory_cfg.seed, **task)
            models = fit_theory(theory_cfg, pool[: size * NUM_ACTIONS], held_out, task, progress=progress)
            models.save(path)
            found = path
        meta = models.metadata
        rows.append(
            {
                "examples_per_action": size,
                "prior": meta["prior"],
                "state_error": meta["held_out_state_error"],
                "reward_error": meta["held_out_reward_error"],
                **explanation_size(models, held_out),
                "fit_seconds": meta["fit_seconds"],
                "path": str(found),
            }
        )
    return rows


def ship_theories(rows: list[dict]) -> list[Path]:
    """Copies the theories of ``rows`` (:func:`train_theories`'s) into the package's
    ``shipped_theories/<hash>/``, atomically, for :func:`load_theory` to find on a fresh machine."""
    shipped = []
    for row in rows:
        source = Path(row["path"])
        target = SHIPPED / source.parent.name / source.name
        if source != target:
            with atomic_write(target, "wb") as f:
                f.write(source.read_bytes())
        shipped.append(target)
    return shipped


def fit_theory(theory_cfg, transitions, held_out, task: dict, *, progress: bool = False) -> ActionModels:
    """One theory: its prior chosen by cross-validation on ``transitions`` alone
    (:func:`select_prior`), then fitted on all of them; held-out errors and provenance in its
    metadata. The held-out set is only ever used for Fig. 3c's errors. ``progress``: a bar
    over each of the two fits' steps."""
    start = time.perf_counter()
    prior, scores = select_prior(theory_cfg, transitions, progress=progress)
    models = _fit(theory_cfg, transitions, NUM_ACTIONS, prior, theory_cfg.steps, theory_cfg.batch_size, progress)
    errors = models.evaluate(held_out)
    models.metadata.update(
        prior=prior,
        prior_validation_loss=scores,
        task=task_config(**task),
        held_out_state_error=errors["state"],
        held_out_reward_error=errors["reward"],
        held_out_transitions=held_out.numel(),
        fit_seconds=time.perf_counter() - start,
        seed=theory_cfg.seed,
    )
    return models


def select_prior(theory_cfg, transitions, *, progress: bool = False) -> tuple[float, dict[str, float]]:
    """:func:`ebnn_rl.models.select_prior` with the theory's settings (``priors``, ``folds``,
    ``selection_steps`` of ``selection_batch_size``)."""
    c = theory_cfg  # a single prior needs no selection settings
    return models_lib.select_prior(
        transitions, c.priors, folds=c.get("folds"), steps=c.get("selection_steps"),
        batch_size=c.get("selection_batch_size"), hidden=c.hidden, lr=c.lr, seed=c.seed, angle_dims=ANGLE_DIMS,
        progress=progress,
    )  # fmt: skip


def _fit(theory_cfg, transitions, num_actions: int, prior, steps: int, batch_size: int, progress=False):
    return models_lib.fit_action_models(
        transitions, num_actions, theory_cfg.hidden, prior, steps=steps, batch_size=batch_size, lr=theory_cfg.lr,
        seed=theory_cfg.seed, angle_dims=ANGLE_DIMS, progress=progress, desc=f"theory fit (prior {prior})",
    )  # fmt: skip


def load_theory(theory_cfg, size: int, task: dict, *, progress: bool = False) -> ActionModels:
    """The theory of ``size`` examples per action: the cached or shipped one, else trained
    first (and cached), saying so: it is the one long step of a first run."""
    path = theory_path(theory_cfg, size, task)
    found = existing_theory(path)
    if found is None:
        print(f"training the domain theory of {size} examples per action (once; cached at {path})", flush=True)
        train_theories(theory_cfg, task, [size], progress=progress)
        found = path
    return ActionModels.load(found, obs_dim=OBS_DIM, num_actions=NUM_ACTIONS, task=task_config(**task))


def write_fig3c(rows: list[dict], results_dir: str | os.PathLike) -> tuple[Path, Path]:
    """``fig3c.csv`` and ``fig3c.png``: held-out squared error against training size (log-log)."""
    plt = pyplot()

    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = results_dir / "fig3c.csv", results_dir / "fig3c.png"
    fields = ["examples_per_action", "prior", "state_error", "reward_error"]
    fields += ["jacobian_deviation", "reward_gradient_norm"]
    with atomic_write(csv_path, newline="") as f:
        writer = csv.DictWriter(f, fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    sizes = [r["examples_per_action"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.loglog(sizes, [r["state_error"] for r in rows], "o-", label="next state (mean sq. error per entry)")
    ax.loglog(sizes, [r["reward_error"] for r in rows], "s-", label="reward (mean sq. error)")
    ax.set_xlabel("training examples per action")
    ax.set_ylabel("held-out squared error")
    ax.set_title("Domain theories (cf. Mitchell & Thrun 1993, Fig. 3c)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, png_path)
    return csv_path, png_path
