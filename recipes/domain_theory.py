"""Shared helpers for domain theories: where they live, how one is trained, Fig. 3c."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import time
from pathlib import Path

import torch

from ebnn_rl._utils import atomic_write
from ebnn_rl.models import ActionModels
from envs.navigation import task_config
from envs.transitions import collect_transitions

OBS_DIM, NUM_ACTIONS, ANGLE_DIMS = 4, 5, (1, 3)


def theory_path(theory_dir: str | os.PathLike, size: int, task: dict) -> Path:
    """``<dir>/<task hash>/theory_<size>.pt``: theories of different tasks never collide."""
    digest = hashlib.sha1(json.dumps(task_config(**task), sort_keys=True).encode()).hexdigest()[:10]
    return Path(theory_dir) / digest / f"theory_{size}.pt"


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
        path = theory_path(theory_cfg.dir, size, task)
        if path.exists() and not overwrite:
            models = ActionModels.load(path, obs_dim=OBS_DIM, num_actions=NUM_ACTIONS, task=task_config(**task))
        else:
            if pool is None:
                pool = collect_transitions(sizes[-1], theory_cfg.seed, **task)
            models = fit_theory(theory_cfg, pool[: size * NUM_ACTIONS], held_out, task)
            models.save(path)
        meta = models.metadata
        rows.append(
            {
                "examples_per_action": size,
                "state_error": meta["held_out_state_error"],
                "reward_error": meta["held_out_reward_error"],
                **explanation_size(models, held_out),
                "fit_seconds": meta["fit_seconds"],
                "path": str(path),
            }
        )
    return rows


def explanation_size(models: ActionModels, transitions) -> dict[str, float]:
    """How far a theory's explanations are from "no theory" on ``transitions``: the mean
    ``‖J − I‖_F`` of its model Jacobians (0 for a constant increment, i.e. ``s' = s + const``)
    and the mean ``‖ρ‖`` of its reward gradients (0 for a constant reward head)."""
    _, _, jac, rho = models.explain(transitions["observation"], transitions["action"])
    eye = torch.eye(models.obs_dim, dtype=jac.dtype)
    return {
        "jacobian_deviation": (jac - eye).norm(dim=(-2, -1)).mean().item(),
        "reward_gradient_norm": rho.norm(dim=-1).mean().item(),
    }


def fit_theory(theory_cfg, transitions, held_out, task: dict) -> ActionModels:
    """One theory: fit on ``transitions``, held-out errors and provenance in its metadata."""
    start = time.perf_counter()
    models = ActionModels(OBS_DIM, NUM_ACTIONS, theory_cfg.hidden, angle_dims=ANGLE_DIMS)
    models.fit(
        transitions,
        steps=theory_cfg.steps,
        batch_size=theory_cfg.batch_size,
        lr=theory_cfg.lr,
        prior=theory_cfg.prior,
        seed=theory_cfg.seed,
    )
    errors = models.evaluate(held_out)
    models.metadata.update(
        task=task_config(**task),
        held_out_state_error=errors["state"],
        held_out_reward_error=errors["reward"],
        held_out_transitions=held_out.numel(),
        fit_seconds=time.perf_counter() - start,
        seed=theory_cfg.seed,
    )
    return models


def load_theory(theory_cfg, size: int, task: dict, *, progress: bool = False) -> ActionModels:
    """The theory of ``size`` examples per action, trained first if it is missing."""
    path = theory_path(theory_cfg.dir, size, task)
    if not path.exists():
        train_theories(theory_cfg, task, [size], progress=progress)
    return ActionModels.load(path, obs_dim=OBS_DIM, num_actions=NUM_ACTIONS, task=task_config(**task))


def write_fig3c(rows: list[dict], results_dir: str | os.PathLike) -> tuple[Path, Path]:
    """``fig3c.csv`` and ``fig3c.png``: held-out squared error against training size (log-log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = results_dir / "fig3c.csv", results_dir / "fig3c.png"
    fields = ["examples_per_action", "state_error", "reward_error", "jacobian_deviation", "reward_gradient_norm"]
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
    with atomic_write(png_path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)
    return csv_path, png_path
