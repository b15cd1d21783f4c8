"""The navigation task: mechanics, rewards and ends, geometry, start sets, the TorchRL env."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from envs import navigation as nav
from envs.torchrl_env import make_env

ARENA = nav.Arena()


def one_hot(a: int) -> torch.Tensor:
    return torch.nn.functional.one_hot(torch.tensor(a), 5)


def step_from(env, pose, action):
    td = env.reset(TensorDict(start_pose=torch.tensor(pose, dtype=torch.float64)))
    return env.step(td.set("action", one_hot(action)))


def replay(actions):
    """A policy that plays ``actions`` in order."""
    it = iter(actions)

    def policy(td):
        return td.set("action", next(it))

    return policy


@pytest.fixture(scope="module")
def env():
    return make_env(seed=0)


def test_check_env_specs(env):
    check_env_specs(env)
    assert env.observation_spec["observation"].dtype == torch.float32
    assert env.action_spec.shape == (5,)
    assert env.reward_spec.dtype == torch.float32


def test_deterministic_for_a_seed():
    a = make_env(seed=3).rollout(40, break_when_any_done=False)
    b = make_env(seed=3).rollout(40, policy=replay(a["action"]), break_when_any_done=False)
    torch.testing.assert_close(a["next", "observation"], b["next", "observation"])
    c = make_env(seed=4).rollout(1)
    assert not torch.equal(a["observation"][0], c["observation"][0])


@pytest.mark.parametrize("action", range(5))
def test_each_action_turns_and_steps(env, action):
    pose = np.array([-0.6, -0.6, 0.3])
    out = step_from(env, pose, action)["next"]
    after = env.physics.agent_pose()
    turn = np.deg2rad(nav.DEFAULT_TURN_ANGLES[action])
    expected_xy = pose[:2] + 0.15 * np.array([np.cos(0.3 + turn), np.sin(0.3 + turn)])
    np.testing.assert_allclose(after[:2], expected_xy, atol=1e-4)
    assert abs(nav.wrap_angle(after[2] - 0.3 - turn)) < 1e-3
    assert out["reward"].item() == 0 and not out["done"].item()
    # the observation is the local view of the pose actually reached
    np.testing.assert_allclose(out["observation"].numpy(), ARENA.local_view(after), atol=1e-5)


def test_goal_gives_plus_one_and_terminates(env):
    out = step_from(env, [0.45, 0.45, np.pi / 4], 2)["next"]
    assert out["reward"].item() == 1.0
    assert out["terminated"].item() and out["done"].item() and not out["truncated"].item()


@pytest.mark.parametrize(
    "pose, touched",
    [([0.9, -0.5, 0.0], "wall_east"), ([-0.5, 0.9, np.pi / 2], "wall_north"), ([-0.42, -0.05, 0.0], "obstacle")],
)
def test_collision_gives_minus_one_and_terminates(env, pose, touched):
    out = step_from(env, pose, 2)["next"]
    assert env.physics.touched() == touched
    assert out["reward"].item() == -1.0
    assert out["terminated"].item() and not out["truncated"].item()


def test_graze_during_the_move_counts():
    # Moving down-right past the obstacle's top-right corner, the path comes within 0.045 of it
    # (agent radius 0.05): a brief contact, although both the start and the end pose are free.
    env = make_env(seed=0, step_size=0.3)
    corner = np.array(ARENA.obstacle) + ARENA.obstacle_size
    start = [corner[0] - 0.04, corner[1] + 0.1036, 0.0]
    out = step_from(env, start, 1)["next"]
    assert ARENA.is_free(np.array(start[:2])) and ARENA.is_free(env.physics.agent_pose()[:2])
    assert out["reward"].item() == -1.0 and env.physics.touched() == "obstacle"
    assert out["terminated"].item()


def test_step_limit_truncates():
    env = make_env(seed=0, step_limit=4)
    # +90 then -90, twice: a zig-zag that stays in free space
    td = env.reset(TensorDict(start_pose=torch.tensor([-0.6, 0.5, 0.0])))
    policy = replay([one_hot(a) for a in (4, 0, 4, 0)])
    roll = env.rollout(10, policy=policy, tensordict=td, auto_reset=False)
    assert roll.shape == (4,)
    assert roll["next", "truncated"][-1].item() and not roll["next", "terminated"][-1].item()
    assert roll["next", "reward"].sum().item() == 0


def test_pose_round_trip():
    rng = np.random.default_rng(0)
    poses = np.stack([ARENA.sample_start(rng) for _ in range(500)])
    back = ARENA.pose_from_local_view(ARENA.local_view(poses))
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(nav.wrap_angle(back[:, 2] - poses[:, 2]), 0, atol=1e-9)


def test_local_view_bearings_in_range():
    poses = np.random.default_rng(1).uniform(-1, 1, size=(1000, 3)) * [1, 1, 10]
    view = ARENA.local_view(poses)
    assert np.all(view[:, [1, 3]] > -np.pi) and np.all(view[:, [1, 3]] <= np.pi)
    assert nav.wrap_angle(-np.pi) == np.pi


def test_reset_to_given_pose(env):
    pose = torch.tensor([0.2, -0.7, 1.0])
    td = env.reset(TensorDict(start_pose=pose))
    np.testing.assert_allclose(td["observation"].numpy(), ARENA.local_view(pose.numpy()), atol=1e-6)


def test_random_starts_are_free_and_outside_goal():
    env = make_env(seed=7)
    for _ in range(50):
        env.reset()
        pose = env.physics.agent_pose()
        assert ARENA.is_free(pose[:2]) and not ARENA.in_goal(pose[:2])


def test_test_starts_fixed_free_and_distinct():
    a, b = nav.test_starts(100, seed=0), nav.test_starts(100, seed=0)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (100, 3)
    assert ARENA.is_free(a[:, :2]).all() and not ARENA.in_goal(a[:, :2]).any()
    assert not np.array_equal(a, nav.test_starts(100, seed=1))
    val = nav.validation_starts(100, seed=0)
    assert np.linalg.norm(a[:, None] - val[None], axis=-1).min() > 1e-6  # no start is shared
    # training starts of a seeded env are not the test set
    env = make_env(seed=0)
    train = []
    for _ in range(5):
        env.reset()
        train.append(env.physics.agent_pose())
    train = np.stack(train)
    assert np.linalg.norm(train[:, None, :2] - a[None, :, :2], axis=-1).min() > 1e-6


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"goal": (-0.05, -0.05)}, "goal"),
        ({"goal": (0.2, 0.2)}, "goal"),
        ({"step_size": 0.0}, "step_size"),
        ({"step_size": -1.0}, "step_size"),
        ({"turn_angles": (0, 90)}, "turn_angles"),
        ({"goal": (0.95, 0.0)}, "goal"),
        ({"obstacle_size": -0.1}, "obstacle_size"),
        ({"step_limit": 0}, "step_limit"),
        ({"observation_noise": -0.1}, "observation_noise"),
    ],
)
def test_invalid_task_kwargs(kwargs, name):
    with pytest.raises(ValueError, match=name):
        make_env(**kwargs)


def test_unknown_task_kwarg():
    with pytest.raises(TypeError, match="goall"):
        make_env(goall=(0, 0))


def test_bad_start_pose(env):
    with pytest.raises(ValueError, match="start_pose"):
        env.reset(TensorDict(start_pose=torch.tensor([*ARENA.obstacle, 0.0])))


@pytest.mark.parametrize("action", [[1, 1, 0, 0, 0], [0, 0, 0, 0], [0.5, 0.5, 0, 0, 0], [0, 0, 0, 0, 0]])
def test_wrong_action(env, action):
    td = env.reset()
    with pytest.raises(ValueError, match="one-hot"):
        env.step(td.set("action", torch.tensor(action)))


def test_noise_is_seeded_and_changes_outcomes():
    kwargs = dict(observation_noise=0.01, actuation_noise=0.05)
    actions = [one_hot(i % 5) for i in range(10)]
    runs = []
    for seed in (0, 0, 1):
        env = make_env(seed=seed, **kwargs)
        runs.append(env.rollout(10, policy=replay(actions), break_when_any_done=False))
    torch.testing.assert_close(runs[0]["next", "observation"], runs[1]["next", "observation"])
    assert not torch.allclose(runs[0]["next", "observation"], runs[2]["next", "observation"])


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_observations_of_many_envs_at_once_are_each_envs_own(noise):
    """``observe`` (the evaluator's batch) gives what each env's ``get_observation`` gives, bit
    for bit, and leaves each noise stream where ``get_observation`` leaves it."""
    one, many = ([nav.reach(observation_noise=noise, actuation_noise=noise, random=s) for s in range(6)] for _ in "ab")
    for env in one + many:
        env.reset()
    rng = np.random.default_rng(0)
    for _ in range(8):  # the physics moved on by random actions (an episode's end does not matter here)
        for a, b in zip(one, many):
            action = int(rng.integers(5))
            for env in (a, b):
                env.task.before_step(action, env.physics)
                env.physics.step(nav.N_SUB_STEPS)
        want = np.stack([a.task.get_observation(a.physics)["observation"] for a in one])
        got = nav.observe([b.task for b in many], [b.physics for b in many])
        assert got.dtype == np.float32 and np.array_equal(got, want)
        assert all(a.task.random.normal() == b.task.random.normal() for a, b in zip(one, many))


def test_observe_refuses_tasks_it_cannot_see_at_once():
    envs = [nav.reach(), nav.reach(goal=(-0.55, 0.55))]
    with pytest.raises(ValueError, match="different arenas"):
        nav.observe([e.task for e in envs], [e.physics for e in envs])
    with pytest.raises(ValueError, match="one physics per task"):
        nav.observe([envs[0].task], [envs[0].physics, envs[0].physics])
    with pytest.raises(ValueError, match="at least one"):
        nav.observe([], [])


def test_position_jacobian_matches_finite_differences():
    poses = np.stack([ARENA.sample_start(np.random.default_rng(i)) for i in range(20)])
    jac = ARENA.position_jacobian(ARENA.local_view(poses))
    eps = 1e-6
    for k in range(2):
        step = np.zeros(3)
        step[k] = eps
        diff = (ARENA.local_view(poses + step) - ARENA.local_view(poses - step)) / (2 * eps)
        np.testing.assert_allclose(jac[..., k], diff, atol=1e-5)


def test_every_timestep_validates_against_the_tasks_own_specs():
    # reset, ordinary steps, a terminal step (contact or goal) and a truncated one (step limit)
    seen = set()
    for seed in range(6):
        env = nav.reach(random=seed, step_limit=8)
        specs = env.observation_spec(), env.reward_spec(), env.discount_spec(), env.action_spec()
        rng = np.random.default_rng(seed)
        ts = env.reset()
        while True:
            specs[0]["observation"].validate(ts.observation["observation"])
            if not ts.first():
                specs[1].validate(ts.reward)
                specs[2].validate(ts.discount)
            if ts.last():
                seen.add("terminal" if ts.discount == 0 else "truncated")
                break
            action = specs[3].dtype.type(rng.integers(5))
            specs[3].validate(action)
            ts = env.step(action)
    assert seen == {"terminal", "truncated"}


# ------------------------------------------------------------------- the transfer variants

VARIANTS = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "recipes" / "config" / "task").glob("*.yaml"))


def variant(name: str) -> dict:
    path = Path(__file__).resolve().parents[1] / "recipes" / "config" / "task" / f"{name}.yaml"
    return yaml.safe_load(path.read_text()) or {}


@pytest.mark.parametrize("name", VARIANTS)
def test_every_task_variant_passes_the_original_tasks_checks(name):
    """Each task in recipes/config/task (the transfer study's variants and the original): specs,
    seeded determinism, the goal's +1 and the obstacle's -1 as terminations, and its own fixed
    test starts, free and outside its goal."""
    kwargs = variant(name)
    arena = nav.Arena(**{k: v for k, v in kwargs.items() if k in nav.Arena.__dataclass_fields__})
    env = make_env(seed=0, **kwargs)
    check_env_specs(env)
    a = make_env(seed=3, **kwargs).rollout(30, break_when_any_done=False)
    b = make_env(seed=3, **kwargs).rollout(30, policy=replay(a["action"]), break_when_any_done=False)
    torch.testing.assert_close(a["next", "observation"], b["next", "observation"])
    gx, gy = arena.goal
    heading = np.arctan2(-gy, -gx) + np.pi  # facing the goal from the arena's centre side
    start = [gx - 0.2 * np.cos(heading), gy - 0.2 * np.sin(heading), heading]  # outside the goal (radius 0.15)
    assert not arena.in_goal(np.array(start[:2]))
    out = step_from(env, start, 2)["next"]  # straight on: ends 0.05 short of the goal's centre
    assert out["reward"].item() == 1.0 and out["terminated"].item()
    ox, oy = arena.obstacle
    out = step_from(env, [ox - arena.obstacle_size - arena.agent_radius - 0.03, oy, 0.0], 2)["next"]
    assert out["reward"].item() == -1.0 and env.physics.touched() == "obstacle"
    starts = nav.test_starts(100, seed=0, **kwargs)
    np.testing.assert_array_equal(starts, nav.test_starts(100, seed=0, **kwargs))
    assert arena.is_free(starts[:, :2]).all() and not arena.in_goal(starts[:, :2]).any()
    assert len(np.unique(starts, axis=0)) == 100
    view = arena.local_view(starts)
    np.testing.assert_allclose(arena.pose_from_local_view(view)[:, :2], starts[:, :2], atol=1e-9)


# ------------------------------------------------------------ real-valued actions
@pytest.fixture(scope="module")
def continuous_env():
    return make_env(seed=0, continuous=True)


def test_continuous_variant_and_dm_controls_point_mass_pass_check_env_specs(continuous_env):
    from torchrl.envs import DMControlEnv

    check_env_specs(continuous_env)
    spec = continuous_env.action_spec
    assert spec.shape == (2,) and (spec.space.low == -1).all() and (spec.space.high == 1).all()
    point_mass = DMControlEnv("point_mass", "easy")  # dm_control's own task, the other one
    check_env_specs(point_mass)
    assert point_mass.action_spec.shape == (2,)


@pytest.mark.parametrize("action, turn_deg, fraction", [((0.0, 1.0), 0.0, 1.0), ((-1.0, 0.0), -90.0, 0.5),
                                                        ((0.5, -1.0), 45.0, 0.0), ((1.0, 1.0), 90.0, 1.0)])  # fmt: skip
def test_a_continuous_action_turns_and_steps_by_its_values(continuous_env, action, turn_deg, fraction):
    pose = np.array([-0.6, -0.6, 0.3])
    td = continuous_env.reset(TensorDict(start_pose=torch.tensor(pose)))
    out = continuous_env.step(td.set("action", torch.tensor(action, dtype=torch.float64)))["next"]
    after = continuous_env.physics.agent_pose()
    heading = 0.3 + np.deg2rad(turn_deg)
    np.testing.assert_allclose(
        after[:2], pose[:2] + 0.15 * fraction * np.array([np.cos(heading), np.sin(heading)]), atol=1e-4
    )
    assert abs(nav.wrap_angle(after[2] - heading)) < 1e-3
    np.testing.assert_allclose(out["observation"].numpy(), ARENA.local_view(after), atol=1e-5)


def test_continuous_actions_match_the_discrete_ones_at_their_values():
    # a = (turn / 90°, 1) is the discrete action of that turn: the same episode, step by step
    discrete, continuous = make_env(seed=5), make_env(seed=5, continuous=True)
    actions = [0, 4, 2, 3, 1, 2]
    a = discrete.rollout(6, policy=replay([one_hot(i) for i in actions]), break_when_any_done=False)
    values = [torch.tensor([nav.DEFAULT_TURN_ANGLES[i] / 90.0, 1.0], dtype=torch.float64) for i in actions]
    b = continuous.rollout(6, policy=replay(values), break_when_any_done=False)
    torch.testing.assert_close(a["next", "observation"], b["next", "observation"])
    torch.testing.assert_close(a["next", "reward"], b["next", "reward"])


@pytest.mark.parametrize("action", [(1.5, 0.0), (float("nan"), 0.0), (0.0, 0.0, 0.0)])
def test_a_bad_continuous_action_is_refused(continuous_env, action):
    td = continuous_env.reset()
    with pytest.raises(ValueError, match="continuous"):
        continuous_env.step(td.set("action", torch.tensor(action, dtype=torch.float64)))


def test_point_mass_transitions_repeat_each_action_as_torchrls_frame_skip_does():
    """A theory's training transition of ``frame_skip`` control steps is the step TorchRL's
    ``DMControlEnv(frame_skip=...)`` takes from the same state: the same next state, the summed reward."""
    from torchrl.envs import DMControlEnv

    from envs.transitions import collect_continuous_transitions

    data = collect_continuous_transitions(3, seed=1, task="point_mass", frame_skip=8)
    one = collect_continuous_transitions(3, seed=1, task="point_mass")
    torch.testing.assert_close(data["observation"], one["observation"])  # the same states and actions drawn
    env = DMControlEnv("point_mass", "easy", frame_skip=8)
    for i in range(3):
        env.reset()
        with env._env.physics.reset_context():
            env._env.physics.data.qpos[:] = data["observation"][i, :2].double().numpy()
            env._env.physics.data.qvel[:] = data["observation"][i, 2:].double().numpy()
        out = env.step(TensorDict(action=data["action"][i].double()))["next"]
        nxt = torch.cat([out["position"], out["velocity"]]).float()
        torch.testing.assert_close(data["next", "observation"][i], nxt, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(data["next", "reward"][i], out["reward"].float(), atol=1e-5, rtol=1e-5)
    assert not torch.allclose(data["next", "observation"], one["next", "observation"])  # eight steps go further


@pytest.mark.parametrize("task, frame_skip", [("navigation", 2), ("point_mass", 0), ("point_mass", 1.5)])
def test_a_bad_frame_skip_is_refused(task, frame_skip):
    from envs.transitions import collect_continuous_transitions

    with pytest.raises(ValueError, match="frame_skip"):
        collect_continuous_transitions(2, task=task, frame_skip=frame_skip)
