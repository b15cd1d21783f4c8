"""The point_mass diagnosis of docs/continuous.md: on the held-out transitions, each
theory's reward gradient ``‖∂r̂/∂s‖`` and LOB*'s one-step accuracy by reward band; on the
study's runs, the critic's logged loss and slope error early and late (median over runs).

    python recipes/studies/continuous/diagnose.py [--runs recipes/results/continuous_point_mass/runs]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from ebnn_rl import functional as F
from recipes.continuous_theories import held_out, load_theory

BANDS = {"far (r < 1e-3)": (0.0, 1e-3), "near (1e-3 <= r < 0.5)": (1e-3, 0.5), "on (r >= 0.5)": (0.5, np.inf)}


def theories(sizes=(16384, 64)) -> None:
    cfg = OmegaConf.load(Path(__file__).parents[2] / "config" / "td3" / "td3_ebnn.yaml").ebnn
    data = held_out("point_mass", frame_skip=8)
    r = data["next", "reward"]
    for size in sizes:
        model = load_theory(cfg.theory_dir, "point_mass", size, cfg.theory_hidden, cfg.theory_steps,
                            cfg.theory_prior, frame_skip=8)  # fmt: skip
        s = data["observation"].clone().requires_grad_(True)
        predicted, r_hat = model(s, data["action"])
        (grad,) = torch.autograd.grad(r_hat.sum(), s)
        observed = (data["next", "observation"], r)
        accuracy = F.one_step_accuracy((predicted.detach(), r_hat.detach()), observed, cfg.max_prediction_error)
        accuracy = accuracy.flatten()
        for band, (lo, hi) in BANDS.items():
            m = ((r >= lo) & (r < hi)).flatten()
            miss = (r_hat.detach() - r).flatten()[m].abs().median()
            print(f"theory {size}, {band}: {int(m.sum())} transitions, median |dr/ds| "
                  f"{grad[m].norm(dim=-1).median():.3g}, median |r_hat - r| {miss:.3g}, "
                  f"mean accuracy {accuracy[m].mean():.3f}")  # fmt: skip


def logs(runs: Path) -> None:
    for condition in sorted(p for p in runs.iterdir() if p.is_dir()):
        for key in ("q_loss", "slope_error"):
            files = sorted(condition.glob(f"seed_*/*/scalars/train/{key}.csv"))
            if not files:
                continue
            rows = [np.loadtxt(f, delimiter=",", ndmin=2) for f in files]
            early = np.median([np.median(a[a[:, 0] <= 10000, 1]) for a in rows])
            late = np.median([np.median(a[a[:, 0] > 40000, 1]) for a in rows])
            print(f"{condition.name} {key}: first 10,000 frames {early:.3g}, last 10,000 {late:.3g} ({len(rows)} runs)")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="recipes/results/continuous_point_mass/runs")
    args = parser.parse_args(argv)
    theories()
    logs(Path(args.runs))


if __name__ == "__main__":
    main()
