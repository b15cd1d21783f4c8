"""The navigation task's picture in a rerun recording: walls, obstacle and goal, static, under
``arena/`` (the entity tree :func:`ebnn_rl.rerun_log.default_blueprint` mounts)."""

from __future__ import annotations

import numpy as np
import rerun as rr

from envs.navigation import Arena


def log_arena(recording: rr.RecordingStream, arena: Arena) -> None:
    """The static arena: walls as a closed line strip, the obstacle box, the goal circle."""
    s = arena.size
    walls = np.array([[-s, -s], [s, -s], [s, s], [-s, s], [-s, -s]])
    recording.log("arena/walls", rr.LineStrips2D([walls], colors=[[90, 90, 100]], radii=0.01), static=True)
    recording.log(
        "arena/obstacle",
        rr.Boxes2D(centers=[arena.obstacle], half_sizes=[[arena.obstacle_size] * 2], colors=[[160, 80, 80]]),
        static=True,
    )
    recording.log(
        "arena/goal",
        rr.Ellipses2D(centers=[arena.goal], half_sizes=[[arena.goal_radius] * 2], colors=[[80, 170, 80]]),
        static=True,
    )
