"""The EBNN navigation task (dm_control) and its TorchRL env."""

from envs.navigation import SUITE, Arena, start_poses, test_starts, validation_starts
from envs.torchrl_env import NavigationEnv, make_env

__all__ = ["SUITE", "Arena", "NavigationEnv", "make_env", "start_poses", "test_starts", "validation_starts"]
