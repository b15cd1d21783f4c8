"""The navigation task as a TorchRL environment."""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs.libs.dm_control import DMControlWrapper

from envs import navigation

START_POSE_KEY = "start_pose"


class NavigationEnv(DMControlWrapper):
    """``DMControlWrapper`` around :func:`envs.navigation.reach`.

    Adds two things the plain wrapper lacks: a reset to a given pose (put ``"start_pose"``,
    ``(x, y, heading)``, in the tensordict passed to ``reset``), and a clear error for an
    action that is not a one-hot vector over the five actions.
    """

    @property
    def task(self) -> navigation.Navigation:
        return self._env.task

    @property
    def physics(self) -> navigation.Physics:
        return self._env.physics

    @property
    def arena(self) -> navigation.Arena:
        return self._env.task.arena

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and START_POSE_KEY in tensordict.keys():
            self.task.set_start_pose(tensordict.get(START_POSE_KEY).detach().cpu().double().numpy())
        return super()._reset(tensordict, **kwargs)

    def read_action(self, action):
        """One-hot action tensor -> action index, refusing anything that is not one-hot (a
        continuous task's action ``[2]`` goes through as it is; the task checks its range)."""
        values = action.detach().cpu().numpy()
        if self.task.continuous:
            if values.shape != (2,):
                raise ValueError(f"a continuous navigation action has shape [2], got {tuple(values.shape)}")
            return values.astype("float64")
        n = len(self.task.turns)
        if values.shape != (n,) or not (((values == 0) | (values == 1)).all() and values.sum() == 1):
            raise ValueError(
                f"action must be one-hot over {n} actions (shape [{n}]), "
                f"got shape {tuple(values.shape)}: {values.tolist()}"
            )
        return int(values.argmax())


def make_env(seed: int | None = 0, device: str = "cpu", *, continuous: bool = False, **task_kwargs) -> NavigationEnv:
    """The TorchRL navigation env: one-hot action spec of 5 (``continuous``: a bounded
    ``[2]`` action in ``[−1, 1]``, :func:`envs.navigation.reach_continuous`), float32
    ``observation`` (the local view), ``reward`` and ``("next", "terminated" / "truncated" / "done")``.

    ``seed`` seeds the training start poses (and noise, if any); ``task_kwargs`` go to
    :func:`envs.navigation.reach`.
    """
    task = navigation.reach_continuous if continuous else navigation.reach
    env = NavigationEnv(task(**task_kwargs), device=device)
    if seed is not None:
        env.set_seed(seed)
    return env
