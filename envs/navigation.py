"""EBNN navigation domain: a point mass with a heading in a walled arena (dm_control style).

The paper's robot world (Mitchell & Thrun 1993, Fig. 3a): a square room with a square obstacle
and a goal circle. The agent sees only its *local view*
``(d_goal, θ_goal, d_obstacle, θ_obstacle)``: distances to the goal's and the obstacle's
centres and their bearings relative to its heading, in (−π, π].

Mechanics of one action (deterministic unless noise is asked for): action ``a`` turns the
heading by ``turn_angles[a]`` and moves forward ``step_size`` along the new heading. The move is
carried out by three critically damped MuJoCo position servos (x, y, yaw) whose targets are set
once in ``before_step``; the physics then runs ``N_SUB_STEPS`` steps of ``0.02 s``, which settles
the servos to within about 1e-5 of their targets. Contacts are on: walls and the obstacle stop
the agent, and any contact between the agent and them during the move (checked after every
physics step, not only at the end) ends the episode with reward −1. Ending a move inside the
goal circle ends it with +1. Both are terminations (discount 0); the step limit is a truncation.
"""

from __future__ import annotations

import collections
import dataclasses
import inspect
import math
import os
import xml.etree.ElementTree as ET

import mujoco as mj
import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import containers
from dm_env import specs

from ebnn_rl.functional import wrap_angle  # one wrap for the task's numpy and the library's torch

N_SUB_STEPS = 25
DEFAULT_TURN_ANGLES = (-90.0, -45.0, 0.0, 45.0, 90.0)
# The task's facts, for whatever models it: an observation is the local view (d_goal, θ_goal,
# d_obstacle, θ_obstacle), whose bearings (dims 1 and 3) wrap at ±π; one action per turn angle.
OBS_DIM, ANGLE_DIMS, NUM_ACTIONS = 4, (1, 3), len(DEFAULT_TURN_ANGLES)
_WALL_THICKNESS = 0.05
_WALLS = ("wall_north", "wall_south", "wall_east", "wall_west")
# Streams for start-pose sets; training starts come from the task's own RandomState instead.
_SPLIT_STREAMS = {"test": 0x7E57, "validation": 0x7A1D}
_MAX_REJECTIONS = 10_000

SUITE = containers.TaggedTasks()


@dataclasses.dataclass(frozen=True)
class Arena:
    """The fixed geometry of the world, and the map between poses and local views.

    ``size`` is the half-width of the free square inside the walls; ``obstacle_size`` the
    obstacle's half-width; a pose is ``(x, y, heading)`` in world coordinates.
    """

    size: float = 1.0
    goal: tuple[float, float] = (0.55, 0.55)
    goal_radius: float = 0.15
    obstacle: tuple[float, float] = (-0.05, -0.05)
    obstacle_size: float = 0.2
    agent_radius: float = 0.05

    def __post_init__(self):
        object.__setattr__(self, "goal", _pair("goal", self.goal))
        object.__setattr__(self, "obstacle", _pair("obstacle", self.obstacle))
        for name in ("size", "goal_radius", "obstacle_size", "agent_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        reach = self.size - self.agent_radius
        if max(abs(c) for c in self.goal) + self.goal_radius > self.size:
            raise ValueError(f"goal {self.goal} with radius {self.goal_radius} leaves the arena")
        if max(abs(c) for c in self.obstacle) + self.obstacle_size > reach:
            raise ValueError(f"obstacle {self.obstacle} does not fit inside the arena")
        gap = _box_distance(np.asarray(self.goal), self.obstacle, self.obstacle_size)
        if gap < self.goal_radius + self.agent_radius:
            raise ValueError(f"goal {self.goal} (radius {self.goal_radius}) is inside or touching the obstacle")
        object.__setattr__(self, "_centres", np.array([self.goal, self.obstacle]))  # built once, not per step

    def local_view(self, pose) -> np.ndarray:
        """Pose ``[..., 3]`` -> local view ``[..., 4]`` = (d_goal, θ_goal, d_obstacle, θ_obstacle)."""
        pose = np.asarray(pose, dtype=np.float64)
        delta = self._centres - pose[..., None, :2]  # [..., 2 centres, xy]
        view = np.empty(delta.shape)  # [..., 2 centres, (distance, bearing)]
        view[..., 0] = np.hypot(delta[..., 0], delta[..., 1])
        view[..., 1] = wrap_angle(np.arctan2(delta[..., 1], delta[..., 0]) - pose[..., 2:3])
        return view.reshape(*pose.shape[:-1], OBS_DIM)

    def pose_from_local_view(self, observation) -> np.ndarray:
        """Local view ``[..., 4]`` -> pose ``[..., 3]``, the inverse of :meth:`local_view`.

        With ``u(θ) = (cos θ, sin θ)`` and heading ``φ``, the agent sees the goal at world
        bearing ``φ + θ_g``, so ``G − O = R(φ) v`` with ``v = d_g u(θ_g) − d_o u(θ_o)``: ``φ`` is
        the angle from ``v`` to ``G − O`` (unique, since ``v = 0`` would put the agent on both
        centres). The position is the mean of the two centres' back-projections, which agree for
        a consistent view and give a sensible point for a model's inconsistent prediction.
        """
        obs = np.asarray(observation, dtype=np.float64)
        d_g, t_g, d_o, t_o = (obs[..., i] for i in range(4))
        goal, obstacle = np.asarray(self.goal), np.asarray(self.obstacle)
        v = np.stack([d_g * np.cos(t_g) - d_o * np.cos(t_o), d_g * np.sin(t_g) - d_o * np.sin(t_o)], -1)
        between = goal - obstacle
        heading = wrap_angle(np.arctan2(between[1], between[0]) - np.arctan2(v[..., 1], v[..., 0]))
        from_goal = goal - d_g[..., None] * _unit(heading + t_g)
        from_obstacle = obstacle - d_o[..., None] * _unit(heading + t_o)
        xy = 0.5 * (from_goal + from_obstacle)
        return np.concatenate([xy, heading[..., None]], axis=-1)

    def position_jacobian(self, observation) -> np.ndarray:
        """``∂(local view)/∂(x, y)`` ``[..., 4, 2]`` at the pose seen in ``observation [..., 4]``.

        For a centre ``c`` with ``u = c − p``: ``∂d/∂p = −u/‖u‖`` and ``∂θ/∂p = (u_y, −u_x)/‖u‖²``.
        """
        xy = self.pose_from_local_view(observation)[..., :2]
        rows = []
        for centre in (self.goal, self.obstacle):
            u = np.asarray(centre) - xy
            r2 = np.maximum((u**2).sum(-1, keepdims=True), 1e-12)
            rows += [-u / np.sqrt(r2), np.stack([u[..., 1], -u[..., 0]], -1) / r2]
        return np.stack(rows, axis=-2)

    def is_free(self, xy) -> np.ndarray:
        """Whether the agent placed at ``xy [..., 2]`` touches neither a wall nor the obstacle."""
        xy = np.asarray(xy, dtype=np.float64)
        inside = np.all(np.abs(xy) < self.size - self.agent_radius, axis=-1)
        return inside & (_box_distance(xy, self.obstacle, self.obstacle_size) > self.agent_radius)

    def in_goal(self, xy) -> np.ndarray:
        """Whether ``xy [..., 2]`` lies in the goal circle."""
        delta = np.asarray(xy, dtype=np.float64) - np.asarray(self.goal)
        return np.hypot(delta[..., 0], delta[..., 1]) <= self.goal_radius

    def sample_start(self, random: np.random.RandomState | np.random.Generator) -> np.ndarray:
        """A uniform collision-free pose outside the goal, any heading, by rejection."""
        uniform = random.uniform
        for _ in range(_MAX_REJECTIONS):
            xy = uniform(-self.size, self.size, size=2)
            heading = uniform(-np.pi, np.pi)
            if self.is_free(xy) and not self.in_goal(xy):
                return np.array([xy[0], xy[1], heading])
        raise RuntimeError("could not sample a free start pose; is the arena almost full?")


def _pair(name, value) -> tuple[float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be two finite numbers (x, y), got {value!r}")
    return float(arr[0]), float(arr[1])


def _unit(angle) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def _box_distance(xy, centre, half_size) -> np.ndarray:
    """Euclidean distance from points ``[..., 2]`` to an axis-aligned square (0 inside)."""
    outside = np.maximum(np.abs(np.asarray(xy) - np.asarray(centre)) - half_size, 0.0)
    return np.hypot(outside[..., 0], outside[..., 1])


def start_poses(n: int = 100, seed: int = 0, *, split: str = "test", **arena_kwargs) -> np.ndarray:
    """A fixed, seeded set of ``n`` start poses ``[n, 3]`` for evaluation.

    ``split="test"`` is the performance measure; ``split="validation"`` is for tuning. Each split
    draws from its own ``numpy`` stream keyed by ``(split, seed)``, never from the
    ``RandomState(seed)`` that a seeded env uses for training starts, so the sets are disjoint
    in seed from training and from each other.
    """
    if split not in _SPLIT_STREAMS:
        raise ValueError(f"split must be one of {sorted(_SPLIT_STREAMS)}, got {split!r}")
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    arena = Arena(**arena_kwargs)
    rng = np.random.default_rng([_SPLIT_STREAMS[split], seed])
    return np.stack([arena.sample_start(rng) for _ in range(n)])


def test_starts(n: int = 100, seed: int = 0, **arena_kwargs) -> np.ndarray:
    """The fixed test set of start poses ``[n, 3]`` (see :func:`start_poses`)."""
    return start_poses(n, seed, split="test", **arena_kwargs)


test_starts.__test__ = False  # not a pytest test


def validation_starts(n: int = 100, seed: int = 0, **arena_kwargs) -> np.ndarray:
    """A validation set of start poses ``[n, 3]``, disjoint from the test set."""
    return start_poses(n, seed, split="validation", **arena_kwargs)


def get_model(arena: Arena) -> str:
    """The MJCF of ``navigation.xml`` with its geometry set from ``arena``, by element name."""
    with open(os.path.join(os.path.dirname(__file__), "navigation.xml")) as f:
        root = ET.fromstring(f.read())
    geoms = {g.get("name"): g for g in root.iter("geom")}
    s, t = arena.size, _WALL_THICKNESS
    walls = {
        "wall_north": ((0, s + t), (s + 2 * t, t)),
        "wall_south": ((0, -s - t), (s + 2 * t, t)),
        "wall_east": ((s + t, 0), (t, s + 2 * t)),
        "wall_west": ((-s - t, 0), (t, s + 2 * t)),
    }
    for name, ((x, y), (hx, hy)) in walls.items():
        geoms[name].set("pos", f"{x} {y} {t}")
        geoms[name].set("size", f"{hx} {hy} {t}")
    geoms["ground"].set("size", f"{s + 3 * t} {s + 3 * t} .1")
    ox, oy = arena.obstacle
    geoms["obstacle"].set("pos", f"{ox} {oy} {t}")
    geoms["obstacle"].set("size", f"{arena.obstacle_size} {arena.obstacle_size} {t}")
    gx, gy = arena.goal
    geoms["goal"].set("pos", f"{gx} {gy} .001")
    geoms["goal"].set("size", f"{arena.goal_radius} .001")
    r = arena.agent_radius
    geoms["agent"].set("size", f"{r}")
    geoms["agent_nose"].set("pos", f"{r} 0 0")
    return ET.tostring(root, encoding="unicode")


class Physics(mujoco.Physics):
    """Physics with the domain's named quantities, and contact tracking over sub-steps."""

    def agent_pose(self) -> np.ndarray:
        """``(x, y, heading)`` with the heading wrapped to (−π, π]."""
        x, y, yaw = self.data.qpos
        return np.array([x, y, wrap_angle(yaw)])

    def set_agent_pose(self, pose) -> None:
        """Places the agent at rest at ``pose`` with its servos holding it there."""
        self.data.qpos[:] = pose
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = pose

    def touched(self) -> str | None:
        """Name of the wall or obstacle the agent touched during the last step, if any."""
        return getattr(self, "_touched", None)

    def step(self, nstep: int = 1) -> None:
        """Steps ``nstep`` times, recording any contact on the way (a graze counts too)."""
        model, data = self.model.ptr, self.data.ptr
        self._touched = None
        with self.check_invalid_state():
            for _ in range(nstep):
                mj.mj_step(model, data)
                if data.ncon and self._touched is None:  # inline: a call per sub-step costs more than the test
                    self._record_contact(data)
            mj.mj_forward(model, data)  # contacts of the final state
            self._record_contact(data)

    def _record_contact(self, data) -> None:
        if data.ncon and self._touched is None:
            pair = data.contact.geom[0]
            other = pair[1] if pair[0] == self.model.name2id("agent", "geom") else pair[0]
            self._touched = self.model.id2name(int(other), "geom")


class Navigation(base.Task):
    """Reach the goal circle without touching a wall or the obstacle.

    Args:
        arena: the geometry (``Arena``).
        step_size: forward distance of one move.
        turn_angles: the five turns, in degrees, one per action.
        observation_noise: standard deviation of Gaussian noise added to each local-view entry.
        actuation_noise: relative standard deviation of the step length and, in radians, of
            the turn (both drawn through ``self.random``).
        random: seed or ``RandomState`` for start poses and noise.
        continuous: real-valued actions instead: ``a = (a_turn, a_step)`` in
            ``[−1, 1]²`` turns by ``a_turn · max(|turn_angles|)`` and moves
            ``step_size · (a_step + 1) / 2``: the discrete actions' range of turns, any step
            length up to theirs.
    """

    def __init__(
        self,
        arena: Arena,
        *,
        step_size: float = 0.15,
        turn_angles=DEFAULT_TURN_ANGLES,
        observation_noise: float = 0.0,
        actuation_noise: float = 0.0,
        random=None,
        continuous: bool = False,
    ):
        if not step_size > 0:
            raise ValueError(f"step_size must be positive, got {step_size!r}")
        turn_angles = tuple(float(a) for a in turn_angles)
        if len(turn_angles) != 5:
            raise ValueError(f"turn_angles must give 5 angles (one per action), got {len(turn_angles)}")
        for name, value in (("observation_noise", observation_noise), ("actuation_noise", actuation_noise)):
            if not value >= 0:
                raise ValueError(f"{name} must be non-negative, got {value!r}")
        self.arena = arena
        self.step_size = float(step_size)
        self.turns = np.deg2rad(turn_angles)
        self.observation_noise = float(observation_noise)
        self.actuation_noise = float(actuation_noise)
        self.continuous = bool(continuous)
        self._start_pose = None
        self._reached = False
        super().__init__(random=random)

    def set_start_pose(self, pose) -> None:
        """Makes the next episode start at ``pose = (x, y, heading)`` (once)."""
        pose = np.asarray(pose, dtype=np.float64).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"start_pose must be three finite numbers (x, y, heading), got {pose!r}")
        if not self.arena.is_free(pose[:2]):
            raise ValueError(f"start_pose {pose.tolist()} touches a wall or the obstacle")
        self._start_pose = pose

    def action_spec(self, physics):
        if self.continuous:
            return specs.BoundedArray((2,), np.float64, -1.0, 1.0, name="action")
        return specs.DiscreteArray(len(self.turns), name="action")

    def turn_and_step(self, action) -> tuple[float, float]:
        """The turn (radians) and the step length an action asks for, before any noise."""
        if self.continuous:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
            if a.shape != (2,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0 + 1e-6):
                raise ValueError(f"a continuous action must be two finite numbers in [-1, 1], got {a.tolist()}")
            a = np.clip(a, -1.0, 1.0)
            return float(a[0] * np.abs(self.turns).max()), float(self.step_size * (a[1] + 1.0) / 2.0)
        action = int(action)
        if not 0 <= action < len(self.turns):
            raise ValueError(f"action must be in [0, {len(self.turns)}), got {action}")
        return float(self.turns[action]), self.step_size

    def initialize_episode(self, physics):
        pose, self._start_pose = self._start_pose, None
        if pose is None:
            pose = self.arena.sample_start(self.random)
        physics.set_agent_pose(pose)
        self._reached = False
        super().initialize_episode(physics)

    def before_step(self, action, physics):
        turn, step = self.turn_and_step(action)
        x, y, yaw = physics.data.qpos
        if self.actuation_noise:
            turn += self.random.normal(0.0, self.actuation_noise)
            step *= 1.0 + self.random.normal(0.0, self.actuation_noise)
        heading = yaw + turn
        physics.set_control([x + step * math.cos(heading), y + step * math.sin(heading), heading])

    def after_step(self, physics):
        self._reached = physics.touched() is None and bool(self.arena.in_goal(physics.data.qpos[:2]))

    def get_observation(self, physics):
        return collections.OrderedDict(observation=observe([self], [physics])[0])

    def get_reward(self, physics):
        # float32, as reward_spec says (a Python float would validate as float64)
        if physics.touched() is not None:
            return np.float32(-1.0)
        return np.float32(1.0 if self._reached else 0.0)

    def get_termination(self, physics):
        if physics.touched() is not None or self._reached:
            return 0.0  # discount 0: TorchRL reads a LAST step with discount 0 as `terminated`
        return None


def observe(tasks, physics) -> np.ndarray:
    """The observations ``[n, OBS_DIM]`` (float32) of ``n`` envs of one arena, ``tasks[i]`` seeing
    ``physics[i]``: the local views computed at once, then each task's observation noise drawn
    from its own stream. :meth:`Navigation.get_observation` is the case ``n = 1``."""
    if not len(tasks) == len(physics) > 0:
        raise ValueError(f"observe needs one physics per task, and at least one: got {len(tasks)} and {len(physics)}")
    arena = tasks[0].arena
    if any(t.arena is not arena and t.arena != arena for t in tasks):
        raise ValueError("observe computes the views of envs of one arena: these tasks have different arenas")
    qpos = np.stack([p.data.qpos for p in physics])  # [n, 3]
    poses = np.concatenate([qpos[:, :2], wrap_angle(qpos[:, 2:])], axis=-1)  # Physics.agent_pose, batched
    views = arena.local_view(poses)
    for view, task in zip(views, tasks):
        if task.observation_noise:
            view += task.random.normal(0.0, task.observation_noise, size=OBS_DIM)
            view[list(ANGLE_DIMS)] = wrap_angle(view[list(ANGLE_DIMS)])
    return views.astype(np.float32)


class _Environment(control.Environment):
    def reward_spec(self):
        return specs.Array(shape=(), dtype=np.float32, name="reward")


@SUITE.add("benchmarking")
def reach(
    step_limit: int = 50,
    *,
    step_size: float = 0.15,
    turn_angles=DEFAULT_TURN_ANGLES,
    observation_noise: float = 0.0,
    actuation_noise: float = 0.0,
    random=None,
    _continuous: bool = False,
    **arena_kwargs,
) -> control.Environment:
    """The navigation task as a dm_control ``Environment`` (:func:`reach_continuous` its
    real-valued-action variant).

    ``arena_kwargs`` are :class:`Arena`'s fields (``size``, ``goal``, ``goal_radius``,
    ``obstacle``, ``obstacle_size``, ``agent_radius``).
    """
    if int(step_limit) != step_limit or step_limit <= 0:
        raise ValueError(f"step_limit must be a positive integer, got {step_limit!r}")
    unknown = set(arena_kwargs) - {f.name for f in dataclasses.fields(Arena)}
    if unknown:
        raise TypeError(f"unknown navigation task arguments: {sorted(unknown)}")
    arena = Arena(**arena_kwargs)
    physics = Physics.from_xml_string(get_model(arena))
    task = Navigation(
        arena,
        step_size=step_size,
        turn_angles=turn_angles,
        observation_noise=observation_noise,
        actuation_noise=actuation_noise,
        random=random,
        continuous=_continuous,
    )
    control_timestep = physics.timestep() * N_SUB_STEPS
    # Half a step short of the limit, so float rounding in dm_control's
    # `time_limit / control_timestep` can never add a step.
    return _Environment(
        physics,
        task,
        time_limit=(step_limit - 0.5) * control_timestep,
        n_sub_steps=N_SUB_STEPS,
        legacy_step=False,
    )


@SUITE.add("benchmarking")
def reach_continuous(step_limit: int = 50, *, random=None, **kwargs) -> control.Environment:
    """:func:`reach` with real-valued actions (``Navigation(continuous=True)``): the same arena,
    starts, rewards and step limit; ``kwargs`` are :func:`reach`'s."""
    return reach(step_limit, random=random, _continuous=True, **kwargs)


def task_config(**task_kwargs) -> dict:
    """Every argument of :func:`reach` but ``random``, defaults filled in: the identity of a
    task, stored with the models trained on it and compared when they are loaded."""
    arena_fields = {f.name for f in dataclasses.fields(Arena)}
    params = inspect.signature(reach).parameters
    defaults = {k: p.default for k, p in params.items() if p.kind is p.KEYWORD_ONLY or k == "step_limit"}
    defaults.pop("random")
    defaults.pop("_continuous")
    unknown = set(task_kwargs) - arena_fields - set(defaults)
    if unknown:
        raise TypeError(f"unknown navigation task arguments: {sorted(unknown)}")
    arena = Arena(**{k: v for k, v in task_kwargs.items() if k in arena_fields})
    config = {
        **defaults,
        **{k: v for k, v in task_kwargs.items() if k not in arena_fields},
        **dataclasses.asdict(arena),
    }
    return {k: [float(x) for x in v] if isinstance(v, tuple | list) else v for k, v in sorted(config.items())}
