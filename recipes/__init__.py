"""Recipes: Hydra entry points that compose ebnn_rl and envs into runs."""
