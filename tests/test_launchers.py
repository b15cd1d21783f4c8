"""A sweep gives the same runs whichever Hydra launcher runs it: submitit's local executor (the
SLURM path's job files and pickles, without a cluster) and Ray (``hydra/launcher=ray_cluster``,
against a Ray head this test starts on localhost) each reproduce the joblib launcher's curves, and
each, killed part-way and launched again with the same command (``resume=true``, as the study
scripts run), finishes with those same curves."""

from __future__ import annotations

import csv
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SEEDS = 2  # run side by side: a kill after the first checkpoint leaves a run unfinished (checked)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("launchers")]  # one worker: one reference, one Ray head


def sweep_command(launcher: str, sweep_dir: Path, theories: Path) -> list[str]:
    """A small Fig. 4 sweep: one cheap theory, ``SEEDS`` seeds, a checkpoint every 2 episodes."""
    return [
        sys.executable, str(ROOT / "recipes" / "train.py"), "-m", "+sweep=fig4", f"hydra/launcher={launcher}",
        "theory_size=5", "weighting=lob", f"seed=range({SEEDS})", "resume=true", "episodes=6", "checkpoint_every=2",
        "evaluation.eval_every=2", "evaluation.test_starts=10", f"theory.dir={theories}", "theory.steps=200",
        "theory.selection_steps=100", "theory.held_out_per_action=100", f"hydra.sweep.dir={sweep_dir}",
    ]  # fmt: skip


def curves(sweep_dir: Path) -> dict[str, list[tuple]]:
    """Every run's curve (episode, steps, success; not its wall time), by its folder in the sweep."""
    out = {}
    for path in sorted(sweep_dir.rglob("metrics.csv")):
        with open(path) as f:
            rows = [(r["episode"], r["env_steps"], r["success_rate"]) for r in csv.DictReader(f)]
        out[str(path.parent.relative_to(sweep_dir))] = rows
    return out


def finished(sweep_dir: Path) -> int:
    return len(list(sweep_dir.rglob("timing.json")))  # written as a run ends


def launch(command: list[str], env: dict, timeout: int = 300) -> None:
    out = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]


def kill_part_way(command: list[str], sweep_dir: Path, env: dict) -> None:
    """Starts the sweep and kills it, launcher and jobs, once a run has written a checkpoint."""
    process = subprocess.Popen(command, cwd=ROOT, env=env, start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 240
    while not any(sweep_dir.rglob("checkpoint.pt")):
        assert process.poll() is None, "the sweep ended before any checkpoint"
        assert time.monotonic() < deadline, "no checkpoint within 240 s"
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert finished(sweep_dir) < SEEDS, "every run had finished: nothing was killed part-way"


@pytest.fixture(scope="module")
def setting(tmp_path_factory):
    """The shared theory cache and the joblib launcher's curves, the reference."""
    tmp = tmp_path_factory.mktemp("launchers")
    env = dict(os.environ, MUJOCO_GL="disable", RL_LOGGING_LEVEL="WARNING")
    theories = tmp / "theories"
    launch([*sweep_command("joblib", tmp / "joblib", theories), "hydra.launcher.n_jobs=2"], env)
    reference = curves(tmp / "joblib")
    assert len(reference) == SEEDS and all(len(rows) == 4 for rows in reference.values())
    return tmp, theories, env, reference


def test_submitit_local_gives_joblibs_runs_and_resumes_a_killed_sweep(setting):
    tmp, theories, env, reference = setting
    launch(sweep_command("submitit_local", tmp / "submitit", theories), env)
    assert curves(tmp / "submitit") == reference
    command = sweep_command("submitit_local", tmp / "submitit_killed", theories)
    kill_part_way(command, tmp / "submitit_killed", env)
    launch(command, env)
    assert curves(tmp / "submitit_killed") == reference


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head(setting):
    """A Ray head on localhost (token authentication, as Ray now requires), stopped afterwards."""
    ray = Path(sys.executable).parent / "ray"  # the environment's own CLI, beside this python
    if not ray.exists():
        pytest.fail("the ray CLI is missing: pip install -e '.[test]' installs hydra-ray-launcher and Ray")
    tmp, _, env, _ = setting
    token = tmp / "ray_token"
    token.write_text(secrets.token_hex(32))
    port = _free_port()
    env = dict(env, RAY_AUTH_TOKEN_PATH=str(token), RAY_USAGE_STATS_ENABLED="0", RAY_ADDRESS=f"127.0.0.1:{port}")
    start = [str(ray), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2",
             "--include-dashboard=false", "--disable-usage-stats"]  # fmt: skip
    out = subprocess.run(start, cwd=tmp, env=env, capture_output=True, text=True, timeout=120)  # workers' folder
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    try:
        yield env
    finally:
        subprocess.run([str(ray), "stop", "--force"], env=env, capture_output=True, timeout=120)


def _no_ray_jobs_running(timeout: float = 60) -> None:
    """Waits until the killed driver's jobs are gone: Ray ends them when it sees the driver die."""
    deadline = time.monotonic() + timeout
    while subprocess.run(["pgrep", "-f", "ray::_run_job"], capture_output=True).returncode == 0:
        assert time.monotonic() < deadline, "the killed sweep's Ray jobs still run"
        time.sleep(0.2)


def test_ray_gives_joblibs_runs_and_resumes_a_killed_sweep(setting, ray_head):
    tmp, theories, _, reference = setting
    env = ray_head
    launch(sweep_command("ray_cluster", tmp / "ray", theories), env)
    assert curves(tmp / "ray") == reference
    command = sweep_command("ray_cluster", tmp / "ray_killed", theories)
    kill_part_way(command, tmp / "ray_killed", env)
    _no_ray_jobs_running()
    launch(command, env)
    assert curves(tmp / "ray_killed") == reference


@pytest.mark.parametrize(
    "launcher, sweep_dir, refused",
    [("ray_cluster", "relative_sweep", True), ("ray_cluster", "/shared/sweep", False), ("joblib", "relative", False)],
)
def test_a_ray_sweep_refuses_a_relative_sweep_dir(launcher, sweep_dir, refused):
    # each Ray job resolves hydra.sweep.dir in its worker's folder (the raylet's, measured)
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    from recipes.run.checks import check_sweep_dir

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        overrides = [f"hydra/launcher={launcher}", f"hydra.sweep.dir={sweep_dir}", "hydra.mode=MULTIRUN", "run_dir=."]
        cfg = compose("train", overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    try:
        if refused:
            with pytest.raises(ValueError, match=r"hydra\.sweep\.dir must be an absolute path"):
                check_sweep_dir()
        else:
            check_sweep_dir()
    finally:
        HydraConfig.instance().cfg = None
