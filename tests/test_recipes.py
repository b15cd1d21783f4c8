"""The training recipe end to end, in subprocesses: smoke runs, recordings, determinism, resume, bad config."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from recipes.run.recording import rerun_cli

pytestmark = pytest.mark.slow  # every test here runs the recipe in subprocesses
ROOT = Path(__file__).resolve().parents[1]
# a small theory, trained once for the whole module into its own folder
THEORY = ["theory.steps=300", "theory.selection_steps=100", "theory.held_out_per_action=200", "theory_size=80"]


@pytest.fixture(scope="module")
def theory_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("theories")


def train(run_dir, theory_dir, *overrides, check=True, wait=True):
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"run_dir={run_dir}", f"theory.dir={theory_dir}",
           "progress=false", *THEORY, *overrides]  # fmt: skip
    env = dict(os.environ, MUJOCO_GL="disable")
    if not wait:
        return subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    if check and out.returncode != 0:
        raise AssertionError(out.stderr[-3000:])
    return out


def metrics(run_dir) -> list[dict]:
    with open(Path(run_dir) / "metrics.csv") as f:
        return list(csv.DictReader(f))


def without_wall_time(rows):
    return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in rows]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, theory_dir):
    run_dir = tmp_path_factory.mktemp("local") / "run"
    out = train(run_dir, theory_dir, "episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20")
    (run_dir.parent / "stdout.txt").write_text(out.stdout)
    return run_dir


def test_a_run_directory_becomes_pictures_read_back_from_its_recording(local_run, tmp_path):
    from recipes import pictures

    rows = pictures.read_recording(local_run / "ebnn.rrd")  # rerun's own reader
    assert pictures.explained_episodes(rows) == [1, 2, 3, 4, 5, 6]
    (path,) = pictures.one(rows, "/episode/observed", "LineStrips2D:strips", 3)
    steps = pictures.episode_rows(rows, "/explanation/accuracy", 3)
    assert len(path) == len(steps) + 1  # the observed positions: the start and each step's end
    assert len(pictures.one(rows, "/episode/predicted", "Points2D:positions", 3)) == len(steps)
    assert all(0 <= r["Scalars:scalars"][0] <= 1 for _, r in steps)  # c_t
    written = pictures.main([str(local_run), "--episode", "3", "--out", str(tmp_path)])
    assert [p.name for p in written] == ["success.png", "episode_3.png"]
    assert all(p.read_bytes().startswith(b"\x89PNG") and p.stat().st_size > 10_000 for p in written)
    assert pictures.main([str(local_run), "--out", str(tmp_path / "last")])[-1].name == "episode_6.png"
    with pytest.raises(SystemExit):  # an episode the recording does not hold: refused, naming what it holds
        pictures.main([str(local_run), "--episode", "99", "--out", str(tmp_path)])


def test_smoke_run_local_quadratic_writes_metrics_and_a_recording(local_run):
    rows = metrics(local_run)
    assert [int(r["episode"]) for r in rows] == [0, 2, 4, 6]
    # a success rate over the 20 test starts is a count of them: k / 20
    assert all(abs(float(r["success_rate"]) * 20 - round(float(r["success_rate"]) * 20)) < 1e-9 for r in rows)
    steps = int(rows[-1]["env_steps"])
    rrd = local_run / "ebnn.rrd"
    assert subprocess.run([rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    counts, values = {}, []
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
        batch = chunk.to_record_batch()
        if chunk.entity_path.startswith("/explanation/") and "Scalars:scalars" in batch.schema.names:
            values += [v for row in batch.column("Scalars:scalars").to_pylist() for v in row]
    for name in ("accuracy", "slope_weight", "value_target", "q_value"):
        assert counts[f"/explanation/{name}"] == steps + 1  # one per step of every episode, and its style
    assert len(values) == 4 * steps  # the style chunk holds no scalars
    for path in ("/episode/observed", "/episode/predicted", "/episode/slope"):
        assert counts[path] == 6
    assert counts["/metrics/success_rate"] == 4
    assert np.isfinite(values).all()
    timing = json.loads((local_run / "timing.json").read_text())  # the study's profile sums these
    phases = ("collect", "explain", "replay", "evaluate")
    assert set(timing) == {*phases, "setup", "run"} and 0 < sum(timing[p] for p in phases) <= timing["run"]
    last = (local_run.parent / "stdout.txt").read_text().splitlines()[-1]  # the run's last line: where its time went
    assert timing["setup"] > 0 and last.startswith(f"time: setup {timing['setup']:.1f} s") and "evaluation" in last


def test_the_study_steps_load_no_torch_until_a_job_runs():
    """A sweep's launcher only composes configs, and the study's steps between sweeps (the kept
    setting, the reports) only read files: importing them must not pull in torch, TorchRL or
    dm_control (about 3-4 s each time); a training job imports them. One process for all."""
    modules = "recipes.train, recipes.studies.tuned, recipes.studies.fig4.report"
    code = f"import sys, {modules}; print(sorted({{'torch', 'torchrl', 'dm_control'}} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "args, overwrite", [((), "false"), (("results_dir=x",), "false"), (("overwrite=true", "results_dir=x"), "true")]
)
def test_the_study_helpers_take_any_arguments(args, overwrite):
    """Sourced under ``set -euo pipefail`` as the study scripts do, with or without ``overwrite=``
    among the extra arguments: a last argument that was not ``overwrite=...`` once failed the
    source, and the study ended at once, silently, with status 1."""
    script = 'set -euo pipefail; study_name=t default_steps="a b"; source recipes/studies/common.sh; echo "$overwrite"'
    out = subprocess.run(["bash", "-c", script, "study", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == overwrite


def test_smoke_run_mlp(tmp_path, theory_dir):
    run_dir = tmp_path / "mlp"
    overrides = ["learner=mlp", "episodes=4", "evaluation.eval_every=2", "evaluation.test_starts=10",
                 "learner.updates_per_sweep=5"]  # fmt: skip
    train(run_dir, theory_dir, *overrides)
    rows = metrics(run_dir)
    assert [int(r["episode"]) for r in rows] == [0, 2, 4]
    # the neural Q was trained (its weights moved from the run's own initialisation, the target
    # network behind them), and the checkpoint holds every real step of the run for a resume
    from hydra import compose, initialize_config_dir

    from recipes.run.build import build

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose("train", overrides=[f"theory.dir={theory_dir}", *THEORY, *overrides, "progress=false"])
    initial = build(cfg).learner.state_dict()["loss"]
    saved = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    trained = saved["learner"]["loss"]
    online = [k for k in initial if k.startswith("value_network_params") and initial[k].is_floating_point()]
    assert online and all(torch.isfinite(trained[k]).all() for k in online)
    assert any(not torch.equal(initial[k], trained[k]) for k in online)
    assert len(saved["replay"]) == int(rows[-1]["env_steps"]) and saved["episode"] == 4


def test_identical_seeds_give_identical_metrics(local_run, tmp_path, theory_dir):
    again = tmp_path / "again"
    train(again, theory_dir, "episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20")
    assert without_wall_time(metrics(again)) == without_wall_time(metrics(local_run))
    other = tmp_path / "other_seed"
    train(other, theory_dir, "episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20", "seed=1")
    assert without_wall_time(metrics(other)) != without_wall_time(metrics(local_run))


def test_killed_and_resumed_run_equals_an_uninterrupted_one(tmp_path, theory_dir):
    # with the theory refined online: the refined theory (and its refit count) is in the checkpoint
    args = ["episodes=40", "checkpoint_every=3", "evaluation.eval_every=3", "evaluation.test_starts=20",
            "refinement=online", "refinement.steps=10"]  # fmt: skip
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    train(whole, theory_dir, *args)
    proc = train(killed, theory_dir, *args, wait=False)
    deadline = time.time() + 120
    while not (killed / "checkpoint.pt").exists() and time.time() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    checkpoint = torch.load(killed / "checkpoint.pt", weights_only=False)  # whole, however the kill fell
    assert checkpoint["episode"] < 40, "the run finished before it could be killed"
    refused = train(killed, theory_dir, *args, "resume=true", "threads=2", check=False)  # other threads round apart
    assert refused.returncode != 0 and "threads" in refused.stderr
    out = train(killed, theory_dir, *args, "resume=true")
    # the resumed process starts where the checkpoint left off, not from episode 0
    assert f"resuming from episode {checkpoint['episode']} " in out.stdout
    assert without_wall_time(metrics(killed)) == without_wall_time(metrics(whole))
    errors = [float(row["theory_state_error"]) for row in metrics(whole)]
    assert len(set(errors)) > 1  # the theory was refined along the way
    # the recording up to the kill is repaired and verifies; the resumed part is a second file
    verify = [rerun_cli(), "rrd", "verify"]
    for rrd in (killed / "ebnn.rrd", killed / "ebnn.1.rrd"):
        assert subprocess.run([*verify, str(rrd)], capture_output=True).returncode == 0
    first = min(
        t for c in RrdReader(str(killed / "ebnn.1.rrd")).stream().to_chunks() if c.entity_path == "/episode/observed"
        for t in c.to_record_batch().column("episode").to_pylist()
    )  # fmt: skip
    assert first == checkpoint["episode"] + 1


def test_resume_refuses_other_settings_and_a_truncated_checkpoint(local_run, tmp_path, theory_dir):
    base = ["episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20"]
    out = train(local_run, theory_dir, *base, "resume=true", "learner=mlp", check=False)
    assert out.returncode != 0 and "settings that differ" in out.stderr and "learner.name" in out.stderr
    copy = tmp_path / "copy"
    shutil.copytree(local_run, copy)
    data = (copy / "checkpoint.pt").read_bytes()
    (copy / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    out = train(copy, theory_dir, *base, "episodes=8", "resume=true", check=False)
    assert out.returncode != 0 and f"cannot read the checkpoint {copy / 'checkpoint.pt'}" in out.stderr
    assert "checkpoint.prev.pt" in out.stderr and "is whole (episode" in out.stderr
    assert without_wall_time(metrics(copy)) == without_wall_time(metrics(local_run))  # nothing overwritten


def test_checkpoint_holds_only_the_stored_transitions(local_run):
    saved = torch.load(local_run / "checkpoint.pt", weights_only=False)
    transitions = saved["replay"].numel()
    assert transitions == int(metrics(local_run)[-1]["env_steps"])
    assert (local_run / "checkpoint.pt").stat().st_size < 2_000 * transitions + 200_000


def test_an_existing_run_is_not_overwritten(local_run, theory_dir):
    out = train(local_run, theory_dir, "episodes=6", check=False)
    assert out.returncode != 0 and "resume=true" in out.stderr


def test_bad_config_fails_before_anything_is_written(tmp_path, theory_dir):
    start = time.perf_counter()
    out = train(tmp_path / "bad", theory_dir, "replay.capacity=0", "exploration.eps_init=1.5", check=False)
    assert out.returncode != 0 and "replay.capacity must be an integer >= 1" in out.stderr
    assert "exploration.eps_init must be a finite number in [0, 1]" in out.stderr  # every problem at once
    assert not any((tmp_path / "bad").glob("*"))
    assert time.perf_counter() - start < 60


def test_a_theory_of_the_original_task_serves_a_transfer_variant(local_run, tmp_path, theory_dir):
    # task=goal_sw with theory.task={} (the original task's): the module's theory is loaded, none is trained
    before = sorted(p.name for p in theory_dir.iterdir())
    run = tmp_path / "transfer"
    train(run, theory_dir, "task=goal_sw", "theory.task={}", "episodes=2", "evaluation.eval_every=2",
          "evaluation.test_starts=10", "logging.rerun=false")  # fmt: skip
    assert sorted(p.name for p in theory_dir.iterdir()) == before and len(metrics(run)) == 2
    out = train(tmp_path / "bad", theory_dir, "task=goal_sw", "+theory.task.goal=[5,5]", check=False)
    assert out.returncode != 0 and "theory.task (the task the theory was trained on)" in out.stderr


def test_missing_theory_that_cannot_be_made(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the theory folder would go")
    start = time.perf_counter()
    out = train(tmp_path / "run", blocker / "theories", check=False)
    assert out.returncode != 0 and "cannot be made" in out.stderr
    assert time.perf_counter() - start < 60


def test_a_theory_trusted_nowhere_learns_exactly_as_the_inductive_learner(local_run, tmp_path, theory_dir):
    # every accuracy 0 (no prediction error is below e_max): every slope weight is 0, and the
    # learner is the inductive one, not a handicapped variant of it
    args = ["episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20"]
    none, distrust = tmp_path / "none", tmp_path / "distrust"
    train(none, theory_dir, *args, "weighting=none")
    train(distrust, theory_dir, *args, "explain.max_prediction_error=1e-12")
    assert without_wall_time(metrics(distrust)) == without_wall_time(metrics(none))


def test_lookahead_of_depth_zero_is_the_plain_recipe(local_run, tmp_path, theory_dir):
    run = tmp_path / "depth0"
    train(run, theory_dir, "episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20", "planner=lookahead",
          "planner.depth=0")  # fmt: skip
    assert without_wall_time(metrics(run)) == without_wall_time(metrics(local_run))


def resumes_exactly(tmp_path, theory_dir, args) -> Path:
    """Runs 6 episodes whole, and 4 then resumed to 6; checks both metrics agree; the whole run's directory."""
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    train(whole, theory_dir, "episodes=6", *args)
    train(resumed, theory_dir, "episodes=4", *args)
    train(resumed, theory_dir, "episodes=6", *args, "resume=true")
    assert without_wall_time(metrics(resumed)) == without_wall_time(metrics(whole))
    return whole


def test_dyna_stores_imagined_episodes_after_each_real_one_and_resumes_exactly(tmp_path, theory_dir):
    # with the theory refined online too: it refits on the real transitions only, then imagines
    args = ["weighting=none", "planner=dyna", "planner.rollouts=3", "planner.horizon=4", "evaluation.eval_every=2",
            "evaluation.test_starts=20", "checkpoint_every=2", "logging.rerun=false", "refinement=online",
            "refinement.steps=5"]  # fmt: skip
    whole = resumes_exactly(tmp_path, theory_dir, args)
    saved = torch.load(whole / "checkpoint.pt", weights_only=False)
    assert saved["refinement"]["refits"] == 6  # one refit per real episode, none per imagined one
    replay = saved["replay"]
    imagined, ids = replay["dyna", "imagined"], replay["collector", "traj_ids"]
    assert imagined.any() and (~imagined).any()
    assert (ids[~imagined] % 4 == 0).all() and set(ids[~imagined].unique().tolist()) == {4, 8, 12, 16, 20, 24}
    assert (ids[imagined] % 4 != 0).all() and (ids.diff() >= 0).all()  # 3 imagined after each real episode


def test_the_curvature_learner_resumes_exactly_and_differs_from_slopes_only(local_run, tmp_path, theory_dir):
    # the curvature targets reach the learner (its curve moves off slopes only), a resumed run is the run,
    # and the same learner with curvature_coef=0 is the slopes-only recipe exactly
    args = ["learner=local_quadratic_curvature", "evaluation.eval_every=2", "evaluation.test_starts=20",
            "checkpoint_every=2", "logging.rerun=false"]  # fmt: skip
    whole = resumes_exactly(tmp_path, theory_dir, args)
    slopes = tmp_path / "slopes"
    train(slopes, theory_dir, "episodes=6", *args, "learner.curvature_coef=0.0")
    assert without_wall_time(metrics(whole)) != without_wall_time(metrics(slopes))
    assert without_wall_time(metrics(slopes)) == without_wall_time(metrics(local_run))


def test_a_gated_planner_trusting_nothing_is_ebnn_exactly(local_run, tmp_path, theory_dir):
    # no step's error is below e_gate: c = 0 everywhere, the lookahead is never asked and Dyna
    # draws nothing, so the run (random numbers included) is the plain EBNN run
    # (the prior trust 0: nothing is acted on before it is measured; the error measure, whose
    # trusts_nothing() sees it: a mean residual may be small where every step's error is large)
    run = tmp_path / "gated_nothing"
    nothing = ["planner=gated", "planner.full_trust_error=0", "planner.trust_error=1e-12"]
    train(run, theory_dir, "episodes=6", "evaluation.eval_every=2", "evaluation.test_starts=20", *nothing,
          "planner.prior_trust=0", "planner.trust_measure=error")  # fmt: skip
    assert without_wall_time(metrics(run)) == without_wall_time(metrics(local_run))


def test_a_gated_planner_acts_on_its_prior_trust_until_the_theory_is_measured(local_run, tmp_path, theory_dir):
    # prior 1: before any real step the policy is the lookahead's (the first evaluation, made
    # before any training, equals a lookahead run's; the learned Q alone scores otherwise)
    common = ["episodes=2", "evaluation.eval_every=2", "evaluation.test_starts=20", "logging.rerun=false"]
    train(tmp_path / "look", theory_dir, *common, "planner=lookahead", "planner.terminal_reward=0.75")
    train(tmp_path / "gated", theory_dir, *common, "planner=gated", "planner.full_trust_error=0",
          "planner.trust_error=1e-12", "planner.prior_trust=1.0")  # fmt: skip
    look, gated = (without_wall_time(metrics(tmp_path / name)) for name in ("look", "gated"))
    assert gated[0] == look[0] and gated[0]["success_rate"] != metrics(local_run)[0]["success_rate"]


def test_a_gated_planner_imagines_from_trusted_starts_and_resumes_exactly(local_run, tmp_path, theory_dir):
    args = ["planner=gated", "planner.rollouts=3", "planner.horizon=4", "planner.depth=1", "planner.trust_error=10",
            "evaluation.eval_every=2", "evaluation.test_starts=20", "checkpoint_every=2",
            "logging.rerun=false"]  # fmt: skip
    whole = resumes_exactly(tmp_path, theory_dir, args)
    assert without_wall_time(metrics(whole)) != without_wall_time(metrics(local_run))  # the gate did act
    imagined = torch.load(whole / "checkpoint.pt", weights_only=False)["replay"]["dyna", "imagined"]
    assert imagined.any() and (~imagined).any()
    assert json.loads((whole / "timing.json").read_text())["trust"] > 0


def run_recipe(script, *overrides):
    cmd = [sys.executable, str(ROOT / "recipes" / script), *overrides]
    return subprocess.run(cmd, env=dict(os.environ, MUJOCO_GL="disable"), cwd=ROOT, capture_output=True, text=True,
                          timeout=300)  # fmt: skip


@pytest.mark.parametrize(
    "overrides, name",
    [
        (["collector.num_envs=2"], "EBNN"),  # a SerialEnv's [envs, T] batches, flattened by the loop
        (["buffer.sampler=slice"], "EBNN"),
        (["ebnn.enabled=false"], "DQN"),  # TorchRL's own DQN, the same loop
    ],
)
def test_torchrl_dqn_recipe_runs_with_ebnn_swapped_in(tmp_path, theory_dir, overrides, name):
    theory = [o.replace("theory_size", "ebnn.theory_size") for o in THEORY]
    out = run_recipe(
        "dqn_ebnn.py", f"hydra.run.dir={tmp_path}", f"theory.dir={theory_dir}", *theory, "collector.total_frames=600",
        "collector.init_random_frames=100", "loss.num_updates=3", "logger.test_interval=300",
        "logger.num_test_episodes=5", *overrides,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"{name}: success" in out.stdout and "after 600 frames" in out.stdout  # len(collector) frame batches
    assert "missing transforms required by the policy" not in out.stderr  # the collector's InitTracker warning
    (success,) = tmp_path.glob("*/scalars/eval/success_rate.csv")  # TorchRL's CSV logger
    assert len(success.read_text().splitlines()) == 2  # evaluated at 300 frames and at the end


@pytest.mark.parametrize(
    "overrides, name",
    [
        (["method=td3"], "TD3 on navigation"),  # TorchRL's own TD3, the same loop
        ([], "EBNN-TD3 on navigation"),
        (
            [
                "task=point_mass",
                "env.max_episode_steps=100",
                "env.frame_skip=4",
                "method=ebnn_state_slopes",
                "checkpoint.every=0",
            ],
            "EBNN-TD3 on point_mass",
        ),
        (["method=dyna", "dyna.rollouts=20"], "Dyna-TD3 on navigation"),
        (
            ["method=dyna", "dyna.rollouts=20", "task=point_mass", "env.max_episode_steps=100", "checkpoint.every=0"],
            "Dyna-TD3 on point_mass",
        ),
        (["method=mage"], "MAGE-TD3 on navigation"),
    ],
)
def test_torchrl_td3_recipe_runs_with_ebnn_swapped_in(tmp_path, overrides, name):
    out = run_recipe(
        "td3_ebnn.py", f"hydra.run.dir={tmp_path}", f"ebnn.theory_dir={tmp_path / 'theories'}", "ebnn.theory_size=64",
        "ebnn.theory_steps=20", "collector.total_frames=400", "collector.init_random_frames=200",
        "collector.frames_per_batch=100", "optim.utd_ratio=0.05", "optim.batch_size=32", "logger.eval_iter=200",
        "logger.eval_episodes=2", *overrides,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"{name}: score" in out.stdout and "after 400 frames" in out.stdout
    assert "missing transforms required by the policy" not in out.stderr  # the collector's InitTracker warning
    (score,) = tmp_path.glob("*/scalars/eval/score.csv")  # TorchRL's CSV logger
    assert len(score.read_text().splitlines()) == 2  # at 200 and 400 frames
    if name.split("-")[0] in ("EBNN", "Dyna", "MAGE"):
        assert len(list((tmp_path / "theories").glob("*.pt"))) == 1  # trained once, kept for the next run
        assert "theory of 64 transitions (once; cached at" in out.stdout  # the first run says why it waits
    if "EBNN" in name:
        assert list(tmp_path.glob("*/scalars/train/slope_error.csv")), "the slope term ran"


def test_pretraining_a_few_theories_does_not_replace_the_committed_fig3c(tmp_path, theory_dir):
    (tmp_path / "fig3c.csv").write_text("examples_per_action\n5\n13\n")
    args = [f"theory.dir={theory_dir}", *THEORY[:3], "theory.sizes=[80]", f"results_dir={tmp_path}", "progress=false",
            f"hydra.run.dir={tmp_path / 'hydra'}"]  # fmt: skip
    out = run_recipe("pretrain_theories.py", *args)
    assert out.returncode != 0 and "overwrite=true" in out.stderr  # main: the table became one row
    assert (tmp_path / "fig3c.csv").read_text() == "examples_per_action\n5\n13\n"
    out = run_recipe("pretrain_theories.py", *args, "overwrite=true")
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "fig3c.csv").read_text().splitlines()[1].startswith("80,")


def test_a_killed_sweep_resumes_with_the_same_command(tmp_path, theory_dir):
    # the study scripts' train(): a Hydra multirun with resume=true (recipes/studies/common.sh)
    def sweep(out, wait=True):
        cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), "-m", "resume=true", "seed=0,1",
               f"hydra.sweep.dir={out}", f"theory.dir={theory_dir}", "progress=false", *THEORY, "episodes=6",
               "checkpoint_every=2", "evaluation.eval_every=2", "evaluation.test_starts=20",
               "logging.rerun=false"]  # fmt: skip
        env = dict(os.environ, MUJOCO_GL="disable")
        if not wait:
            return subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        out = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        return out

    whole, killed = tmp_path / "whole", tmp_path / "killed"
    sweep(whole)
    proc = sweep(killed, wait=False)
    deadline = time.time() + 240
    while not (killed / "1" / "checkpoint.pt").exists() and time.time() < deadline:  # run 0 done, run 1 going
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    assert not (killed / "1" / "timing.json").exists(), "the sweep finished before it could be killed"
    first = (killed / "0" / "timing.json").read_bytes()
    out = sweep(killed)  # the same command again (main: FileExistsError at the first run directory)
    assert "finished already" in out.stdout and "resuming from episode" in out.stdout
    assert (killed / "0" / "timing.json").read_bytes() == first  # the finished run was skipped
    for job in ("0", "1"):
        assert without_wall_time(metrics(killed / job)) == without_wall_time(metrics(whole / job))


def test_dyna_td3_imagines_until_a_terminal_reward_or_the_horizon():
    from tensordict import TensorDict

    from recipes.td3_ebnn import imagine

    def theory(obs, action):  # moves by the action; reward 1 once the first entry passes 1
        nxt = obs + torch.nn.functional.pad(action, (0, obs.shape[-1] - action.shape[-1]))
        return nxt, (nxt[:, :1] > 1).float()

    def policy(td):
        return td.set("action", torch.full((len(td), 2), 0.4))

    start = torch.tensor([[0.0, 0.0], [0.5, 0.0]])  # the second reaches 1.3 at its 2nd step, the first 1.2 at its 3rd
    out = imagine(theory, policy, start, horizon=4, terminal_reward=0.5)
    assert isinstance(out, TensorDict) and len(out) == 5  # 3 steps + 2 steps, none after an ending
    assert out["next", "terminated"].sum() == 2 and out["next", "done"].sum() == 2
    torch.testing.assert_close(out["next", "reward"].sum(), torch.tensor(2.0))


def test_dyna_td3_ends_imagined_episodes_only_where_the_task_does():
    from omegaconf import OmegaConf

    from recipes.td3_ebnn import dyna_terminal_reward

    cfg = lambda name, r=None: OmegaConf.create({"env": {"name": name}, "dyna": {"terminal_reward": r}})  # noqa: E731
    assert dyna_terminal_reward(cfg("navigation")) == 0.5
    assert dyna_terminal_reward(cfg("point_mass")) == float("inf")  # its shaped reward ends nothing
    assert dyna_terminal_reward(cfg("point_mass", 2.0)) == 2.0


def test_td3_recipe_tunes_on_validation_starts_disjoint_from_the_test_starts():
    from omegaconf import OmegaConf

    from recipes.td3_ebnn import eval_starts

    cfg = lambda starts, n=20: OmegaConf.create({"logger": {"eval_starts": starts, "eval_episodes": n}})  # noqa: E731
    test, validation = eval_starts(cfg("test")), eval_starts(cfg("validation"))
    assert not {tuple(p) for p in test[:20]} & {tuple(p) for p in validation[:20]}
    with pytest.raises(ValueError, match=r"logger\.eval_starts must be test or validation"):
        eval_starts(cfg("train"))
    with pytest.raises(ValueError, match=r"logger\.eval_episodes must be at most"):
        eval_starts(cfg("test", 101))


def test_td3_recipe_repeats_actions_only_on_point_mass():
    from omegaconf import OmegaConf

    from recipes.td3_ebnn import make_env

    cfg = lambda name: OmegaConf.create({"env": {"name": name, "frame_skip": 4, "max_episode_steps": None}})  # noqa: E731
    with pytest.raises(ValueError, match=r"env\.frame_skip"):
        make_env(cfg("navigation"), 0)
    env = make_env(cfg("point_mass"), 0)
    steps = env.rollout(1000, break_when_any_done=True)
    assert len(steps) == 250  # dm_control's 1,000 control steps, four to an action


def test_continuous_theories_of_repeated_actions_are_their_own_files_and_fig3c(tmp_path):
    from recipes.continuous_theories import load_theory, theory_path, write_fig3c

    one = theory_path(tmp_path, "point_mass", 64, [8], 5, 1.0)
    assert one == theory_path(tmp_path, "point_mass", 64, [8], 5, 1.0, 1)  # one control step: the old file
    assert theory_path(tmp_path, "point_mass", 64, [8], 5, 1.0, 8) != one
    model = load_theory(tmp_path, "point_mass", 64, [8], 5, 1.0, 8)
    assert model.metadata["frame_skip"] == 8 and theory_path(tmp_path, "point_mass", 64, [8], 5, 1.0, 8).exists()
    assert not one.exists()
    csv_path, png_path = write_fig3c("point_mass", [model], tmp_path / "out")
    assert csv_path.name == "continuous_fig3c_point_mass_frame_skip_8.csv" and png_path.exists()
    assert csv_path.read_text().splitlines()[1].startswith("64,")


def test_td3_recipe_resumes_a_killed_point_mass_run_exactly(tmp_path):
    """A run that stopped 50 frames past its last checkpoint, run again with ``checkpoint.resume``,
    logs exactly the rows of a run that kept no checkpoint and was never stopped (every metric,
    every frame: the networks, optimisers, buffer, collector, both envs and the random state all
    restored, and writing checkpoints draws nothing), its rows past the checkpoint dropped first.
    EBNN-TD3: TD3's whole loop, plus the explainer's writes and the slope term."""
    common = [f"ebnn.theory_dir={tmp_path / 'theories'}", "ebnn.theory_size=64", "ebnn.theory_steps=20",
              "env.name=point_mass", "env.frame_skip=8", "env.max_episode_steps=25", "collector.frames_per_batch=50",
              "collector.init_random_frames=100", "optim.batch_size=32", "logger.eval_iter=100",
              "logger.eval_episodes=1", "checkpoint.resume=true", "ebnn.action_slope_coef=0.5"]  # fmt: skip

    def run(folder, frames, every=100):
        folder_and_frames = f"hydra.run.dir={tmp_path / folder}", f"collector.total_frames={frames}"
        out = run_recipe("td3_ebnn.py", *folder_and_frames, f"checkpoint.every={every}", *common)
        assert out.returncode == 0, out.stderr[-3000:]
        return out.stdout

    run("whole", 300, every=0)
    assert "after 250 frames" in run("killed", 250)  # its last checkpoint at 200, rows logged to 250
    assert "after 300 frames" in run("killed", 300)  # resumed at 200
    logs = {f: {p.relative_to(p.parents[2]): p.read_text() for p in (tmp_path / f).glob("*/scalars/*/*.csv")}
            for f in ("whole", "killed")}  # fmt: skip
    assert logs["whole"].keys() == logs["killed"].keys() and len(logs["whole"]) >= 3
    for name, text in logs["whole"].items():
        assert logs["killed"][name] == text, name
        assert text.splitlines()[-1].startswith("300,"), name
    folder_and_frames = f"hydra.run.dir={tmp_path / 'killed'}", "collector.total_frames=400"
    out = run_recipe("td3_ebnn.py", *folder_and_frames, "checkpoint.every=100", *common, "optim.lr=0.01")
    assert out.returncode != 0 and "other settings (optim.lr)" in out.stderr  # another run's checkpoint


def test_td3_recipe_refuses_checkpoints_it_cannot_resume_exactly():
    from omegaconf import OmegaConf

    from recipes.td3_ebnn import check_checkpointing

    def cfg(name, every, steps=None, batch=250, skip=8):
        return OmegaConf.create({"env": {"name": name, "max_episode_steps": steps, "frame_skip": skip},
                                 "collector": {"frames_per_batch": batch}, "checkpoint": {"every": every}})  # fmt: skip

    check_checkpointing(cfg("navigation", 0))  # none asked: nothing to check
    check_checkpointing(cfg("point_mass", 2500))  # 125-action episodes, two to a batch
    with pytest.raises(ValueError, match=r"checkpoint\.every is for point_mass"):
        check_checkpointing(cfg("navigation", 250))  # its episodes end anywhere
    with pytest.raises(ValueError, match=r"multiple of collector\.frames_per_batch \(250\)"):
        check_checkpointing(cfg("point_mass", 100))
    with pytest.raises(ValueError, match="whole episodes in a batch"):
        check_checkpointing(cfg("point_mass", 250, skip=1))  # 1,000-step episodes
    with pytest.raises(ValueError, match="whole episodes in a batch"):
        check_checkpointing(cfg("point_mass", 240, steps=25, batch=60))


def test_the_dqn_recipes_cached_slice_sampler_draws_what_an_uncached_one_draws():
    # cache_values keeps the trajectory boundaries until the storage is written: the same slices
    from omegaconf import OmegaConf
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer

    from recipes.dqn_ebnn import make_replay_buffer

    cfg = OmegaConf.create({"buffer": {"buffer_size": 100, "batch_size": 24, "sampler": "slice", "slice_len": 4,
                                       "prioritized": False}})  # fmt: skip
    cached = make_replay_buffer(cfg)
    assert cached.sampler.cache_values
    plain = TensorDictReplayBuffer(
        storage=LazyTensorStorage(100), batch_size=24,
        sampler=SliceSampler(slice_len=4, traj_key=("collector", "traj_ids"), strict_length=False,
                             output_layout="batch_time"),
    )  # fmt: skip
    episodes = torch.repeat_interleave(torch.arange(12), torch.tensor([3, 7, 5, 9, 4, 6, 8, 2, 5, 7, 3, 6]))
    step = torch.arange(len(episodes), dtype=torch.float32)
    data = TensorDict({"step": step, ("collector", "traj_ids"): episodes}, batch_size=[len(episodes)])
    for start, stop in ((0, 30), (30, 50), (50, len(episodes))):  # writes between samples clear the cache
        for rb in (cached, plain):
            rb.extend(data[start:stop])
        for draw in range(3):
            torch.manual_seed(draw)
            a = cached.sample()["step"]
            torch.manual_seed(draw)
            assert torch.equal(a, plain.sample()["step"])
