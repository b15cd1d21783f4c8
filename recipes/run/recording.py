"""The run's rerun recordings: opening (and repairing after a kill) and one episode's explanation."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tensordict import TensorDictBase

from ebnn_rl.rerun_log import RerunLogger, log_explanation
from envs import navigation
from envs.picture import log_arena


def open_recording(run_dir: Path, arena: navigation.Arena) -> RerunLogger:
    """``ebnn.rrd``, or on resume the next free ``ebnn.<k>.rrd`` after repairing the last one
    (a killed run leaves a file without its footer; ``rerun rrd merge`` rewrites it whole)."""
    name, k = "ebnn", 0
    while (run_dir / f"{name}.rrd").exists():
        repair_recording(run_dir / f"{name}.rrd")
        k += 1
        name = f"ebnn.{k}"
    logger = RerunLogger(name, str(run_dir), arena_size=arena.size)
    log_arena(logger.recording, arena)
    return logger


def rerun_cli() -> str:
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else (shutil.which("rerun") or "rerun")


def repair_recording(path: Path) -> None:
    check = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True)
    if check.returncode == 0:
        return
    fixed = path.with_suffix(".fixed.rrd")
    subprocess.run(
        [rerun_cli(), "rrd", "merge", "--continue-on-error", str(path), "-o", str(fixed)],
        check=True,
        capture_output=True,
    )
    os.replace(fixed, path)


def record_episode(
    logger: RerunLogger, learner, episode: TensorDictBase, episode_index: int, start: int, arena
) -> None:
    """The explanation of one real ``episode`` as stored (targets from the latest replay), whose
    first step is the run's environment step ``start``."""
    value, slope = learner.value_and_slope(episode["observation"], episode["action"])
    log_explanation(
        logger.recording,
        episode,
        index=episode_index,
        first_step=start,
        to_world=arena.pose_from_local_view,
        position_jacobian=arena.position_jacobian,
        q_value=value,
        q_slope=slope,
    )
