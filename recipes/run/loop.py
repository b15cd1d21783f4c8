"""One training run from its config: its parts built once (``build.py``), the episode loop
(``episode.py``), evaluation, metrics, checkpoints and an exact resume. ``recipes/train.py`` is
its Hydra entry point (and says what a run does)."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from omegaconf import DictConfig
from tqdm.auto import tqdm

from recipes.run import files as F
from recipes.run.build import Components, build
from recipes.run.checks import check_config, check_sweep_dir
from recipes.run.episode import fit_trust, train_episode
from recipes.run.learners import stored
from recipes.run.recording import open_recording, record_episode
from recipes.run.threads import use_threads


def run(cfg: DictConfig) -> None:
    """One whole training run from its (composed) config; see ``recipes/train.py``."""
    check_config(cfg)  # the whole config, before anything is written
    check_sweep_dir()
    use_threads(cfg.threads)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    clock = time.perf_counter()
    c = build(cfg)  # the env, the theory (loaded, or trained on a first run), the learner
    setup = time.perf_counter() - clock
    state = {"episode": 0, "env_steps": 0, "metrics": [], "wall_time_s": 0.0, "seconds": {}}
    checkpoint = run_dir / F.CHECKPOINT
    if cfg.resume and checkpoint.exists():
        state = _resume(checkpoint, cfg, c)
        if state["episode"] >= cfg.episodes:  # finished: a rerun study skips it, its files untouched
            if not (run_dir / "timing.json").exists():  # killed between its last checkpoint and this file
                F.write_timing({**state.get("seconds", {}), "run": state["wall_time_s"]}, run_dir / "timing.json")
            print(f"finished already: {state['episode']} episodes ({run_dir})", flush=True)
            return
        print(f"resuming from episode {state['episode']} ({checkpoint})", flush=True)
    elif checkpoint.exists():
        raise FileExistsError(f"{run_dir} holds a run already: pass resume=true to continue it, or another run_dir")
    logger = open_recording(run_dir, c.env.arena) if cfg.logging.rerun else None
    start_time = time.perf_counter() - state["wall_time_s"]
    seconds = Counter(state.get("seconds", {}))  # time per phase: collect, explain, replay, evaluate
    seconds["setup"] += setup  # outside "run": the parts built, before the first episode
    bar = tqdm(total=cfg.episodes, initial=state["episode"], desc="episodes", disable=not cfg.progress)
    if state["episode"] == 0:
        _evaluate(c, 0, state, seconds, start_time, run_dir, logger, bar)
    for episode in range(state["episode"] + 1, cfg.episodes + 1):
        record = logger is not None and episode % cfg.logging.explanation_every == 0
        data, first, steps = train_episode(c, episode, cfg.replay.sweeps, seconds, targets=record)
        if record:
            record_episode(logger, c.learner, data[first : first + steps], episode, state["env_steps"], c.env.arena)
        state["episode"], state["env_steps"] = episode, state["env_steps"] + steps
        if episode % cfg.evaluation.eval_every == 0 or episode == cfg.episodes:
            _evaluate(c, episode, state, seconds, start_time, run_dir, logger, bar)
        if episode % cfg.checkpoint_every == 0 or episode == cfg.episodes:
            state["seconds"] = dict(seconds)
            _checkpoint(checkpoint, cfg, state, c, start_time, logger)
        bar.update()
    bar.close()
    if logger is not None:
        logger.shutdown()
    seconds["run"] = time.perf_counter() - start_time
    F.write_timing(seconds, run_dir / "timing.json")
    last = state["metrics"][-1]
    print(
        f"{cfg.learner.name}, weighting={cfg.weighting}, theory {cfg.theory_size}/action: "
        f"success {last['success_rate']:.2f} after {last['episode']} episodes, {last['env_steps']} steps, "
        f"{last['wall_time_s']:.0f} s; run directory {run_dir}"
    )
    print(F.time_line(seconds))


def _evaluate(c: Components, episode: int, state: dict, seconds, start_time, run_dir, logger, bar) -> None:
    """The greedy policy's test success after ``episode`` episodes: a row of ``metrics.csv``
    (with the refined theory's errors under refinement), the recording's scalar, the bar."""
    clock = time.perf_counter()
    success = c.evaluator.success_rate(c.action_values)
    seconds["evaluate"] += time.perf_counter() - clock
    wall = round(time.perf_counter() - start_time, 3)
    row = {"episode": episode, "env_steps": state["env_steps"], "success_rate": success, "wall_time_s": wall}
    if c.held_out is not None:  # the refined theory's error on the run's own task
        errors = c.theory.evaluate(c.held_out)
        row.update(theory_state_error=errors["state"], theory_reward_error=errors["reward"])
    state["metrics"].append(row)
    F.write_metrics(state["metrics"], run_dir / "metrics.csv")
    if logger is not None:
        logger.recording.set_time("env_step", sequence=state["env_steps"])
        logger.log_scalar("success_rate", success, step=episode, timeline="episode")
    bar.set_postfix(success=f"{success:.2f}")


def _checkpoint(path, cfg, state, c: Components, start_time, logger) -> None:
    state["wall_time_s"] = time.perf_counter() - start_time
    if logger is not None:
        logger.flush()
    replay = stored(c.rb).clone()  # the stored transitions only: a slice of the storage would save all of it
    full = dict(
        state,
        config=F.resolved_config(cfg),
        learner=c.learner.state_dict(),
        replay=replay,
        exploration=c.egreedy.state_dict(),
        rng=F.rng_state(c.env),
    )
    if c.refinement is not None:
        full["refinement"] = c.refinement.state_dict()
    F.save_checkpoint(path, full)


def _resume(path, cfg, c: Components) -> dict:
    saved = F.load_checkpoint(path)
    differences = F.config_differences(saved.pop("config", {}), F.resolved_config(cfg))
    if differences:
        raise ValueError(
            f"resume=true with settings that differ from the run in {path.parent}:\n  "
            + "\n  ".join(differences)
            + f"\n(only {', '.join(F.RESUMABLE_CHANGES)} may change on a resume)"
        )
    c.learner.load_state_dict(saved.pop("learner"))
    if c.refinement is not None:  # before the replay is re-explained on write: by the refined theory
        c.refinement.load_state_dict(saved.pop("refinement"))
    c.rb.extend(saved.pop("replay"))  # explained again on write: the same explanations
    c.egreedy.load_state_dict(saved.pop("exploration"))
    F.set_rng_state(c.env, saved.pop("rng"))
    if c.trust is not None:  # measured on the restored steps, as it was after the last episode
        fit_trust(c)
    return saved
