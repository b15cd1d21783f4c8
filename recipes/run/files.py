"""What a training run writes and reads back: ``metrics.csv``, checkpoints (with the run's
resolved config, and the previous checkpoint kept until the new one is whole), RNG states.

Every file is written through :func:`ebnn_rl.io.atomic_write`: a kill leaves either the old
file or the new one, never a part.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from ebnn_rl.io import atomic_write, flatten, matches

METRIC_FIELDS = ("episode", "env_steps", "success_rate", "wall_time_s")
THEORY_FIELDS = ("theory_state_error", "theory_reward_error")  # with refinement=online: the refined theory's
CHECKPOINT = "checkpoint.pt"
PREVIOUS = "checkpoint.prev.pt"
# Settings a resume may change: they do not change what the run computes. `episodes` may grow
# (continuing a run for longer gives the longer run's numbers). Not `threads`: torch's reductions
# split over other threads round apart (a refined theory's run drifts from the second thread on).
RESUMABLE_CHANGES = ("run_dir", "resume", "progress", "episodes", "checkpoint_every", "logging.", "learner.cache_size")


def write_metrics(rows: list[dict], path: Path) -> None:
    """``metrics.csv``, rewritten whole and atomically."""
    fields = METRIC_FIELDS + tuple(k for k in THEORY_FIELDS if rows and k in rows[0])
    with atomic_write(path, newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)


def write_timing(seconds: dict, path: Path) -> None:
    """``timing.json``: the run's seconds per phase (collect, explain, replay, evaluate, and
    ``setup``, the parts built before the first episode, outside the rest) and in all (``run``,
    from the first episode on), summed over every session of a resumed run; the study's profile
    adds them up."""
    with atomic_write(path) as f:
        json.dump({k: round(v, 3) for k, v in sorted(seconds.items())}, f, indent=1)


PHASE_NAMES = {"evaluate": "evaluation", "replay": "replay", "collect": "collection", "explain": "explanation",
               "imagine": "imagination", "trust": "trust"}  # fmt: skip


def time_line(seconds: dict) -> str:
    """Where a run's time went, the line a run ends with: its setup, then its ``run`` seconds
    split by phase (largest first) and the rest."""
    run = seconds["run"]
    phases = sorted(((v, PHASE_NAMES.get(k, k)) for k, v in seconds.items() if k not in ("run", "setup")), reverse=True)
    other = run - sum(v for v, _ in phases)
    parts = [f"{name} {v:.1f} s ({v / run:.0%})" for v, name in phases] + [f"other {other:.1f} s ({other / run:.0%})"]
    setup = seconds.get("setup", 0.0)
    return f"time: setup {setup:.1f} s (env, theory, learner), then {run:.1f} s: " + ", ".join(parts)


def resolved_config(cfg: DictConfig) -> dict:
    """The run's config as plain data, every interpolation resolved: what the checkpoint keeps."""
    return OmegaConf.to_container(cfg, resolve=True)


def save_checkpoint(path: Path, state: dict) -> None:
    """``path`` atomically; the checkpoint it replaces stays as ``checkpoint.prev.pt`` (a hard
    link made before the rename), so a whole checkpoint exists at every moment."""
    previous = path.with_name(PREVIOUS)
    if path.exists():
        link = previous.with_suffix(".link")
        if link.exists():
            link.unlink()
        os.link(path, link)
        os.replace(link, previous)
    with atomic_write(path, "wb") as f:
        torch.save(state, f)


def load_checkpoint(path: Path) -> dict:
    """The checkpoint at ``path``, or an error that names it and the last whole one."""
    try:
        return torch.load(path, weights_only=False)
    except Exception as error:  # torch.load's errors name neither the file nor what to do
        previous = path.with_name(PREVIOUS)
        hint = f"no earlier checkpoint ({previous.name}) exists"
        if previous.exists():
            try:
                episode = torch.load(previous, weights_only=False)["episode"]
                hint = f"the previous one, {previous}, is whole (episode {episode}): move it to {path} to resume there"
            except Exception:
                hint = f"the previous one, {previous}, cannot be read either"
        raise RuntimeError(f"cannot read the checkpoint {path} ({type(error).__name__}: {error}); {hint}") from None


def config_differences(saved: dict, current: dict) -> list[str]:
    """Every setting (dotted key) in which two resolved configs differ, but those a resume may change."""
    flat_saved, flat_current = flatten(saved), flatten(current)
    keys = sorted(set(flat_saved) | set(flat_current))
    out = []
    for key in keys:
        if matches(key, RESUMABLE_CHANGES):
            continue
        old, new = flat_saved.get(key, "<absent>"), flat_current.get(key, "<absent>")
        if old != new:
            out.append(f"{key}: {old!r} in the checkpoint, {new!r} now")
    return out


def rng_state(env) -> dict:
    """Every random stream a run draws from: torch's (exploration, sampling) and the env's starts."""
    return {"torch": torch.get_rng_state(), "env": env.task.random.get_state()}


def set_rng_state(env, state: dict) -> None:
    torch.set_rng_state(state["torch"])
    env.task.random.set_state(state["env"])
