"""One training run from its config: the episode loop, evaluation, metrics, checkpoints and an
exact resume. ``recipes/train.py`` is its Hydra entry point (and says what a run does)."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import torch
from omegaconf import DictConfig
from tqdm.auto import tqdm

from envs import navigation
from recipes import run_files as F
from recipes import training as T
from recipes.config_check import check_config
from recipes.evaluation import Evaluator
from recipes.learners import stored
from recipes.recording import open_recording, record_episode


def run(cfg: DictConfig) -> None:
    """One whole training run from its (composed) config; see ``recipes/train.py``."""
    check_config(cfg)  # the whole config, before anything is written
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    task, env, theory = T.make_env_and_theory(cfg)
    torch.manual_seed(cfg.seed)  # after the theory, which may or may not have been trained just now
    arena, step_limit = env.arena, navigation.task_config(**task)["step_limit"]
    explain = T.make_explain(cfg, theory)
    rb = T.make_replay_buffer(cfg, explain)
    refinement = T.make_refinement(cfg, theory, T.theory_task(cfg))
    held_out = _held_out(cfg, task) if refinement is not None else None
    learner = T.make_learner(cfg, env.action_spec)
    greedy, action_values = T.make_greedy(cfg, learner, theory)
    policy, egreedy = T.make_exploration(cfg, greedy, env.action_spec)
    dyna = T.make_dyna(cfg, learner, theory)
    starts = navigation.start_poses(
        cfg.evaluation.test_starts, cfg.evaluation.test_seed, split=cfg.evaluation.split, **_arena(task)
    )
    evaluator = Evaluator(task, starts)
    state = {"episode": 0, "env_steps": 0, "metrics": [], "wall_time_s": 0.0, "seconds": {}}
    checkpoint = run_dir / F.CHECKPOINT
    if cfg.resume and checkpoint.exists():
        state = _resume(checkpoint, cfg, learner, rb, egreedy, env, refinement)
        if state["episode"] >= cfg.episodes:  # finished: a rerun study skips it, its files untouched
            if not (run_dir / "timing.json").exists():  # killed between its last checkpoint and this file
                F.write_timing({**state.get("seconds", {}), "run": state["wall_time_s"]}, run_dir / "timing.json")
            print(f"finished already: {state['episode']} episodes ({run_dir})", flush=True)
            return
        print(f"resuming from episode {state['episode']} ({checkpoint})", flush=True)
    elif checkpoint.exists():
        raise FileExistsError(f"{run_dir} holds a run already: pass resume=true to continue it, or another run_dir")
    logger = open_recording(run_dir, arena) if cfg.logging.rerun else None
    start_time = time.perf_counter() - state["wall_time_s"]
    seconds = Counter(state.get("seconds", {}))  # time per phase: collect, explain, replay, evaluate

    def evaluate(episode: int) -> None:
        clock = time.perf_counter()
        success = evaluator.success_rate(action_values)
        seconds["evaluate"] += time.perf_counter() - clock
        wall = round(time.perf_counter() - start_time, 3)
        row = {"episode": episode, "env_steps": state["env_steps"], "success_rate": success, "wall_time_s": wall}
        if held_out is not None:  # the refined theory's error on the run's own task
            errors = theory.evaluate(held_out)
            row.update(theory_state_error=errors["state"], theory_reward_error=errors["reward"])
        state["metrics"].append(row)
        F.write_metrics(state["metrics"], run_dir / "metrics.csv")
        if logger is not None:
            logger.recording.set_time("env_step", sequence=state["env_steps"])
            logger.log_scalar("success_rate", success, step=episode, timeline="episode")
        bar.set_postfix(success=f"{success:.2f}")

    bar = tqdm(total=cfg.episodes, initial=state["episode"], desc="episodes", disable=not cfg.progress)
    if state["episode"] == 0:
        evaluate(0)
    for episode in range(state["episode"] + 1, cfg.episodes + 1):
        record = logger is not None and episode % cfg.logging.explanation_every == 0
        data, first, steps = T.train_episode(
            env, policy, rb, learner, egreedy, episode, step_limit, cfg.replay.sweeps, seconds, dyna,
            targets=record, refinement=refinement, explain=explain,
        )  # fmt: skip
        if record:
            record_episode(logger, learner, data[first : first + steps], episode, state["env_steps"], arena)
        state["episode"], state["env_steps"] = episode, state["env_steps"] + steps
        if episode % cfg.evaluation.eval_every == 0 or episode == cfg.episodes:
            evaluate(episode)
        if episode % cfg.checkpoint_every == 0 or episode == cfg.episodes:
            state["seconds"] = dict(seconds)
            _checkpoint(checkpoint, cfg, state, learner, rb, egreedy, env, start_time, logger, refinement)
        bar.update()
    bar.close()
    if logger is not None:
        logger.shutdown()
    F.write_timing({**seconds, "run": time.perf_counter() - start_time}, run_dir / "timing.json")
    last = state["metrics"][-1]
    print(
        f"{cfg.learner.name}, weighting={cfg.weighting}, theory {cfg.theory_size}/action: "
        f"success {last['success_rate']:.2f} after {last['episode']} episodes, {last['env_steps']} steps, "
        f"{last['wall_time_s']:.0f} s; run directory {run_dir}"
    )


def _arena(task: dict) -> dict:
    fields = {f for f in navigation.Arena.__dataclass_fields__}
    return {k: v for k, v in task.items() if k in fields}


def _held_out(cfg, task: dict):
    from envs.transitions import collect_transitions

    return collect_transitions(cfg.theory.held_out_per_action, cfg.theory.seed, stream="held_out", **task)


def _checkpoint(path, cfg, state, learner, rb, egreedy, env, start_time, logger, refinement) -> None:
    state["wall_time_s"] = time.perf_counter() - start_time
    if logger is not None:
        logger.flush()
    replay = stored(rb).clone()  # the stored transitions only: a slice of the storage would save all of it
    full = dict(
        state,
        config=F.resolved_config(cfg),
        learner=learner.state_dict(),
        replay=replay,
        exploration=egreedy.state_dict(),
        rng=F.rng_state(env),
    )
    if refinement is not None:
        full["refinement"] = refinement.state_dict()
    F.save_checkpoint(path, full)


def _resume(path, cfg, learner, rb, egreedy, env, refinement) -> dict:
    saved = F.load_checkpoint(path)
    differences = F.config_differences(saved.pop("config", {}), F.resolved_config(cfg))
    if differences:
        raise ValueError(
            f"resume=true with settings that differ from the run in {path.parent}:\n  "
            + "\n  ".join(differences)
            + f"\n(only {', '.join(F.RESUMABLE_CHANGES)} may change on a resume)"
        )
    learner.load_state_dict(saved.pop("learner"))
    if refinement is not None:  # before the replay is re-explained on write: by the refined theory
        refinement.load_state_dict(saved.pop("refinement"))
    rb.extend(saved.pop("replay"))  # explained again on write: the same explanations
    egreedy.load_state_dict(saved.pop("exploration"))
    F.set_rng_state(env, saved.pop("rng"))
    return saved
