"""EBNN Q-learning with experience replay on the navigation task (Mitchell & Thrun 1993, §2.4, §3).

    python recipes/train.py [weighting=none] [learner=mlp] [theory_size=5] [episodes=100]
    python recipes/train.py run_dir=outputs/train/X resume=true
    python recipes/train.py weighting=none planner=dyna      # Dyna / planner=lookahead: model-based baselines
    python recipes/train.py refinement=online theory_size=5  # lifelong: the theory refined from the episodes
    python recipes/train.py task=goal_sw 'theory.task={}'    # a new task, the original task's theory

Each episode is collected with TorchRL's ``env.rollout`` under ε-greedy exploration, explained
once as it is written to the replay buffer (E1-E3), and then replayed: value and slope targets
of every stored episode are recomputed under the current Q (E4, E5) and the learner refitted.
Every ``evaluation.eval_every`` episodes the greedy policy's success rate on the fixed test
starts goes to ``<run_dir>/metrics.csv``; every episode's explanation goes to ``ebnn.rrd``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    # imported here, in the job: a sweep's launcher process only composes configs, and torch,
    # TorchRL and dm_control (about 4 s) load in the processes that run
    from recipes.run.loop import run

    run(cfg)


if __name__ == "__main__":
    main()
