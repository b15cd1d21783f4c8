"""Train the nine domain theories (5 to 8192 examples per action) and plot Fig. 3c.

python recipes/pretrain_theories.py results_dir=outputs/fig3c     # all nine, reused if present
python recipes/pretrain_theories.py overwrite=true                # replace recipes/results/fig3c.*
python recipes/pretrain_theories.py retrain=true results_dir=...  # retrain the theories too
python recipes/pretrain_theories.py ship=true overwrite=true      # and ship them with the package

A results_dir that holds a Fig. 3c already is refused without overwrite=true (a run with a few
sizes would replace the nine-row table with its own).
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from recipes.outputs import refuse_overwrite
from recipes.theories import ship_theories, train_theories, write_fig3c


@hydra.main(config_path="config", config_name="pretrain_theories", version_base="1.3")
def main(cfg: DictConfig) -> None:
    start = time.perf_counter()
    refuse_overwrite(Path(cfg.results_dir) / "fig3c.csv", cfg.overwrite, "a Fig. 3c")
    task = OmegaConf.to_container(cfg.task)
    rows = train_theories(cfg.theory, task, cfg.theory.sizes, overwrite=cfg.retrain, progress=cfg.progress)
    csv_path, png_path = write_fig3c(rows, cfg.results_dir)
    print(f"{'examples/action':>16s} {'state error':>12s} {'reward error':>13s} {'|J - I|':>10s} {'|rho|':>10s}")
    for row in rows:
        print(
            f"{row['examples_per_action']:16d} {row['state_error']:12.5f} {row['reward_error']:13.5f} "
            f"{row['jacobian_deviation']:10.3g} {row['reward_gradient_norm']:10.3g}"
        )
    print(f"theories in {rows[0]['path'].rsplit('/', 1)[0]}; wrote {csv_path} and {png_path}")
    if cfg.ship:
        print(f"shipped with the package: {ship_theories(rows)[0].parent}")
    print(f"wall time {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
