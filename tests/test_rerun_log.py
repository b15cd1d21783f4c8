"""RerunLogger and log_explanation: files that verify, and contents read back with rerun's API."""

from __future__ import annotations

import collections
import subprocess

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader
from tensordict import TensorDict

from ebnn_rl import keys
from ebnn_rl.rerun_log import RerunLogger, log_explanation
from envs.navigation import Arena
from envs.picture import log_arena
from recipes.run.recording import rerun_cli

ARENA = Arena()


def verify(path) -> subprocess.CompletedProcess:
    return subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True)


def rows_per_entity(path) -> collections.Counter:
    counts = collections.Counter()
    for chunk in RrdReader(str(path)).stream().to_chunks():
        counts[chunk.entity_path] += chunk.num_rows
    return counts


def explained_episode(T=7):
    rng = np.random.default_rng(0)
    poses = np.stack([ARENA.sample_start(rng) for _ in range(T + 1)])
    obs = torch.tensor(ARENA.local_view(poses), dtype=torch.float32)
    return TensorDict(
        {
            "observation": obs[:-1],
            "action": torch.nn.functional.one_hot(torch.randint(5, (T,)), 5),
            keys.PREDICTED_OBSERVATION: obs[1:] + 0.01,
            keys.ACCURACY: torch.rand(T, 1),
            keys.SLOPE_WEIGHT: torch.rand(T, 1),
            keys.VALUE_TARGET: torch.randn(T, 1),
            "next": {"observation": obs[1:]},
        },
        batch_size=[T],
    )


def test_logger_methods_write_a_valid_recording(tmp_path):
    logger = RerunLogger("run", str(tmp_path))
    for step in range(5):
        logger.log_scalar("loss", 1.0 / (step + 1), step=step)
    logger.with_prefix("eval").log_metrics({"success": 0.5}, step=3)
    logger.log_str("note", "hello", step=1)
    logger.log_hparams({"gamma": 0.8, "learner": {"name": "local_quadratic"}})
    logger.log_histogram("errors", torch.randn(100), step=2)
    logger.log_video("rollout", torch.randint(0, 255, (3, 3, 8, 8), dtype=torch.uint8))
    logger.shutdown()
    assert verify(logger.path).returncode == 0
    counts = rows_per_entity(logger.path)
    assert counts["/metrics/loss"] == 5 and counts["/metrics/eval/success"] == 1
    assert counts["/log"] == 1 and counts["/hparams"] == 1 and counts["/histograms/errors"] == 1
    assert counts["/videos/rollout"] == 3
    values = [
        chunk.to_record_batch().column("Scalars:scalars").to_pylist()
        for chunk in RrdReader(logger.path).stream().filter(content="/metrics/loss").to_chunks()
    ]
    flat = sorted(v for batch in values for row in batch for v in row)
    assert flat == pytest.approx(sorted(1.0 / (s + 1) for s in range(5)))


def test_log_explanation_contents(tmp_path):
    logger = RerunLogger("explained", str(tmp_path))
    log_arena(logger.recording, ARENA)
    T = 7
    for index in range(2):
        log_explanation(
            logger.recording,
            explained_episode(T),
            index=index,
            to_world=ARENA.pose_from_local_view,
            position_jacobian=ARENA.position_jacobian,
            q_value=torch.randn(T),
            q_slope=torch.randn(T, 4),
        )
    logger.shutdown()
    assert verify(logger.path).returncode == 0
    counts = rows_per_entity(logger.path)
    for name in ("accuracy", "slope_weight", "value_target", "q_value"):
        assert counts[f"/explanation/{name}"] == 2 * T + 1  # a value per step, and its style once (static)
    for path in ("/episode/observed", "/episode/predicted", "/episode/slope"):
        assert counts[path] == 2
    assert counts["/arena/walls"] == counts["/arena/obstacle"] == counts["/arena/goal"] == 1
    arrows = RrdReader(logger.path).stream().filter(content="/episode/slope").to_chunks()
    rows = [row for c in arrows for row in c.to_record_batch().column("Arrows2D:vectors").to_pylist()]
    vectors = np.concatenate([np.array(row) for row in rows])
    assert vectors.shape == (2 * T, 2) and np.isfinite(vectors).all()


def columns(path, entity) -> dict[str, list]:
    """Every column of ``entity``'s rows, concatenated over its chunks."""
    out = collections.defaultdict(list)
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            n = chunk.num_rows
            for name in {*out, *batch.schema.names}:
                out[name] += batch.column(name).to_pylist() if name in batch.schema.names else [None] * n
    return out


def test_the_torchrl_logger_contract(tmp_path):
    logger = RerunLogger("run", str(tmp_path))
    logger.log_scalar("loss", 0.5, step=7)  # its step must not stick to the rows logged after it
    episode = dict(to_world=ARENA.pose_from_local_view, position_jacobian=ARENA.position_jacobian)
    log_explanation(logger.recording, explained_episode(), index=1, first_step=0, **episode)
    clip = torch.randint(0, 255, (1, 2, 3, 4, 4), dtype=torch.uint8)
    logger.log_video("rollout", clip, step=0)
    logger.log_video("rollout", clip, step=5)  # a second clip, at another step: both are kept
    logger.log_histogram("errors", np.arange(10.0), bins=5, step=2)
    logger.log_metrics({"a": 1.0, "b": 2.0}, step=3)
    logger.shutdown()
    path = tmp_path / "run.rrd"
    assert verify(path).returncode == 0
    assert columns(path, "/metrics/loss")["update"] == [7]
    assert set(columns(path, "/explanation/accuracy").get("update", [None])) == {None}  # main: 7 on every row
    video = columns(path, "/videos/rollout")
    assert list(zip(video["update"], video["frame"])) == [(0, 0), (0, 1), (5, 0), (5, 1)]  # main: 2 rows, no step
    histogram = columns(path, "/histograms/errors")
    assert histogram["BarChart:abscissa"][0][0]["buffer"] == pytest.approx([0.0, 1.8, 3.6, 5.4, 7.2])  # left edges
    assert histogram["BarChart:widths"][0] == pytest.approx([1.8] * 5)
    assert columns(path, "/metrics/a")["update"] == [3] and columns(path, "/metrics/b")["update"] == [3]


def test_every_explanation_series_has_its_own_colour(tmp_path):
    from ebnn_rl.rerun_log import SERIES_COLORS

    logger = RerunLogger("run", str(tmp_path))
    episode = dict(to_world=ARENA.pose_from_local_view, position_jacobian=ARENA.position_jacobian)
    for index in (1, 2):
        log_explanation(logger.recording, explained_episode(), index=index, first_step=0, **episode)
    logger.shutdown()
    colours = {}
    for name in SERIES_COLORS:
        rows = columns(logger.path, f"/explanation/{name}")
        (styled,) = [c for c in rows["SeriesLines:colors"] if c is not None]  # once, however many episodes
        colours[name] = tuple(styled)
    assert len(set(colours.values())) == len(SERIES_COLORS)
