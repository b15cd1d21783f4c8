"""Roll random episodes on the navigation task with TorchRL's Collector and print outcomes.

python recipes/random_episodes.py episodes=50 task.step_size=0.2
"""

from __future__ import annotations

import collections

import hydra
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector

from envs.torchrl_env import make_env


def outcome(episode) -> str:
    reward = float(episode["next", "reward"][-1])
    return "goal" if reward > 0 else "collision" if reward < 0 else "step limit"


@hydra.main(config_path="config", config_name="random_episodes", version_base="1.3")
def main(cfg: DictConfig) -> None:
    task = OmegaConf.to_container(cfg.task)
    collector = Collector(
        lambda: make_env(seed=cfg.seed, **task),
        policy=None,
        frames_per_batch=50,
        trajs_per_batch=1,
        traj_format="cat",
        total_frames=-1,
    )
    counts = collections.Counter()
    for i, episode in enumerate(collector):
        counts[outcome(episode)] += 1
        print(f"episode {i:3d}: {episode.shape[0]:2d} steps, {outcome(episode)}")
        if i + 1 == cfg.episodes:
            break
    collector.shutdown()
    print("outcomes:", dict(counts))


if __name__ == "__main__":
    main()
