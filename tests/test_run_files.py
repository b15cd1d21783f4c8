"""Run files: atomic writes, checkpoints that survive a kill mid-write, resume's config comparison."""

from __future__ import annotations

import pytest
import torch

from ebnn_rl.io import atomic_write
from recipes.run import files as F


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_write(path) as f:
        f.write("half of the new")
        raise KeyboardInterrupt  # a kill in the middle of writing
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.csv"]


def test_a_kill_during_a_checkpoint_write_leaves_a_loadable_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / F.CHECKPOINT
    F.save_checkpoint(path, {"episode": 5})
    F.save_checkpoint(path, {"episode": 10})
    assert F.load_checkpoint(path)["episode"] == 10
    assert F.load_checkpoint(tmp_path / F.PREVIOUS)["episode"] == 5

    def dies_halfway(obj, f):
        f.write(b"PK\x03\x04 a partial zip archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        F.save_checkpoint(path, {"episode": 15})
    assert F.load_checkpoint(path)["episode"] == 10  # the last whole checkpoint is still there


def test_a_truncated_checkpoint_names_the_file_and_the_previous_one(tmp_path):
    path = tmp_path / F.CHECKPOINT
    F.save_checkpoint(path, {"episode": 5, "blob": torch.zeros(1000)})
    F.save_checkpoint(path, {"episode": 10, "blob": torch.zeros(1000)})
    data = path.read_bytes()
    path.unlink()  # the previous checkpoint is a hard link: write a new file, do not truncate it in place
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RuntimeError, match=r"cannot read the checkpoint .*checkpoint\.pt") as error:
        F.load_checkpoint(path)
    assert "checkpoint.prev.pt, is whole (episode 5)" in str(error.value)


def test_config_differences_ignore_only_what_does_not_change_the_run():
    saved = {"seed": 0, "episodes": 60, "progress": True, "logging": {"rerun": True}, "learner": {"name": "a", "k": 9}}
    same = {**saved, "episodes": 120, "progress": False, "logging": {"rerun": False}}
    assert F.config_differences(saved, same) == []
    other = {**saved, "learner": {"name": "b", "k": 9}, "seed": 1}
    assert F.config_differences(saved, other) == [
        "learner.name: 'a' in the checkpoint, 'b' now",
        "seed: 0 in the checkpoint, 1 now",
    ]
