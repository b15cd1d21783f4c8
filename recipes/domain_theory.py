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
                "prior": meta["prior"],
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
    """One theory: its prior chosen by cross-validation on ``transitions`` alone
    (:func:`select_prior`), then fitted on all of them; held-out errors and provenance in its
    metadata. The held-out set is only ever used for Fig. 3c's errors."""
    start = time.perf_counter()
    prior, scores = select_prior(theory_cfg, transitions)
    models = _fit(theory_cfg, transitions, NUM_ACTIONS, prior, theory_cfg.steps, theory_cfg.batch_size)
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


def select_prior(theory_cfg, transitions) -> tuple[float, dict[str, float]]:
    """The weight prior of one theory, chosen from ``theory_cfg.priors`` by K-fold
    cross-validation on its own training ``transitions`` (pose ``i``'s five transitions in fold
    ``i mod K``): the prior with the least mean validation loss (squared errors of the state
    increments and the reward, each over its spread in ``transitions``) wins. A fixed prior
    (``priors`` of one value) skips it.

    A prior fixed for every size (``3/n`` per example) shrank the 5-example theory to constants
    (``J = I``, ``ρ = 0``): no theory at all. Chosen this way, every size gets the prior its own
    data support. All ``priors x K x 5`` fits are one stacked :class:`ActionModels` (a
    "virtual action" each), trained for ``selection_steps`` steps of ``selection_batch_size`` each.

    Returns ``(prior, {prior: validation loss})``.
    """
    priors = [float(p) for p in theory_cfg.priors]
    if len(priors) == 1:
        return priors[0], {}
    n_poses = transitions.numel() // NUM_ACTIONS
    folds = min(int(theory_cfg.folds), n_poses)
    fold = torch.arange(transitions.numel()) // NUM_ACTIONS % folds
    action = transitions["action"].argmax(-1)
    split = {"train": ([], []), "valid": ([], [])}
    for p in range(len(priors)):
        for k in range(folds):
            virtual = (p * folds + k) * NUM_ACTIONS
            for name, rows in (("train", fold != k), ("valid", fold == k)):
                rows = rows.nonzero().squeeze(-1)
                split[name][0].append(rows)
                split[name][1].append(virtual + action[rows])
    n_virtual = len(priors) * folds * NUM_ACTIONS
    train, valid = (_relabel(transitions, *split[name], n_virtual) for name in ("train", "valid"))
    per_virtual = torch.tensor(priors).repeat_interleave(folds * NUM_ACTIONS)
    steps, batch = theory_cfg.selection_steps, theory_cfg.selection_batch_size
    models = _fit(theory_cfg, train, n_virtual, per_virtual, steps, batch)
    which = valid["action"].argmax(-1) // (folds * NUM_ACTIONS)
    scale = _output_scale(models, transitions)
    with torch.no_grad():
        pred_obs, pred_rew = models(valid["observation"], valid["action"])
        error = torch.cat(
            [models.increments(valid["next", "observation"], pred_obs), pred_rew - valid["next", "reward"]], -1
        )
        loss = (error / scale).pow(2).mean(-1)
    scores = {str(prior): loss[which == p].mean().item() for p, prior in enumerate(priors)}
    best = min(priors, key=lambda prior: scores[str(prior)])
    return best, scores


def _fit(theory_cfg, transitions, num_actions: int, prior, steps: int, batch_size: int) -> ActionModels:
    models = ActionModels(OBS_DIM, num_actions, theory_cfg.hidden, angle_dims=ANGLE_DIMS)
    return models.fit(
        transitions, steps=steps, batch_size=batch_size, lr=theory_cfg.lr, prior=prior, seed=theory_cfg.seed
    )


def _relabel(transitions, rows: list, actions: list, n_virtual: int):
    data = transitions[torch.cat(rows)].clone()
    data["action"] = torch.nn.functional.one_hot(torch.cat(actions), n_virtual)
    return data


def _output_scale(models: ActionModels, transitions) -> torch.Tensor:
    """The spread of the outputs (increments, reward) over all of a size's transitions: one
    scale for every fold, so that a fold whose own rewards happen to be constant (a floored
    normaliser) does not dominate the score."""
    obs, nxt = transitions["observation"], transitions["next", "observation"]
    out = torch.cat([models.increments(obs, nxt), transitions["next", "reward"]], -1)
    return out.std(0, correction=0).clamp_min(1e-2)


def load_theory(theory_cfg, size: int, task: dict, *, progress: bool = False) -> ActionModels:
    """The theory of ``size`` examples per action, trained first if it is missing."""
    path = theory_path(theory_cfg, size, task)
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
    with atomic_write(png_path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)
    return csv_path, png_path
