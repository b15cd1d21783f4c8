"""The real-valued-action runs' report: ``recipes/td3_ebnn.py`` run directories (their
``.hydra/config.yaml`` and TorchRL's CSV log ``scalars/eval/score.csv``) grouped by method and
theory, the curve's area and the frames to a score threshold per run, IQM over seeds with
rliable's stratified-bootstrap 95% intervals, each method's area minus TD3's, and its wall time
per environment step where the runs' logs lie beside their folders.

    python recipes/studies/continuous/report.py RUN_DIR [RUN_DIR ...] --out DIR [--threshold 0.8]
        [--relative-threshold 0.8] [--tuning TUNE_DIR]
    python recipes/studies/continuous/report.py --kept TUNE_DIR/METHOD [--write TASK_FILE]
        # the kept setting, as overrides; with --write also written into the task's config file
        # (recipes/config/td3/task/<task>.yaml), which every method composes by default

With ``--relative-threshold f`` the thresholds are TD3's final score (the IQM of its runs' last
evaluations: "TD3's final return at the budget") and ``f`` times it, and each
method's frames to them are compared with TD3's as a ratio.
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import numpy as np
import yaml

from ebnn_rl.io import atomic_write
from recipes.outputs import pyplot, save_figure
from recipes.studies import common as R
from recipes.studies.tuning import set_value

ABLATION = " (state slopes)"
BASELINES = ("Dyna-TD3", "MAGE-TD3")


def method(cfg: dict) -> str:
    """``TD3``, ``EBNN-TD3`` (with its theory size; ``state slopes`` for the ablation), ``Dyna-TD3``, ``MAGE-TD3``."""
    e = cfg["ebnn"]
    if e["enabled"]:
        ablation = ABLATION if e.get("action_slope_coef") == 0 else ""
        return f"EBNN-TD3{ablation}, theory {e['theory_size']}"
    for name, label in (("mage", "MAGE-TD3"), ("dyna", "Dyna-TD3")):
        if cfg.get(name, {}).get("enabled"):
            return f"{label}, theory {e['theory_size']}"
    return "TD3"


def load(run_dirs) -> dict[str, list[R.Run]]:
    """Every run below ``run_dirs`` as a :class:`recipes.studies.common.Run` over frames, by method."""
    out: dict[str, list[R.Run]] = {}
    for root in run_dirs:
        for config in sorted(Path(root).rglob(".hydra/config.yaml")):
            run = load_run(config.parent.parent)
            out.setdefault(run.weighting, []).append(run)
    return out


def load_run(folder: Path) -> R.Run:
    """One finished run: ``learner`` is its task, ``weighting`` its :func:`method`, ``episodes``
    the frames of its evaluations."""
    scores = list(folder.glob("*/scalars/eval/score.csv"))
    if len(scores) != 1:
        raise FileNotFoundError(f"{folder} has {len(scores)} scalars/eval/score.csv, not one: not a finished run")
    rows = [line.split(",") for line in scores[0].read_text().split()]
    cfg = yaml.safe_load((folder / ".hydra" / "config.yaml").read_text())
    frames, score = (np.array([float(r[i]) for r in rows]) for i in (0, 1))
    if not len(frames) or frames[-1] < cfg["collector"]["total_frames"]:
        raise ValueError(
            f"{folder} is unfinished (evaluated to {frames[-1:]} of {cfg['collector']['total_frames']} frames)"
        )
    return R.Run(cfg["env"]["name"], method(cfg), cfg["ebnn"]["theory_size"], cfg["seed"], frames, score, cfg, folder)


def kept(tune_dir: Path) -> tuple[list[str], dict[tuple, list[float]], tuple]:
    """One method's tuning (``tune_dir/<setting>/<seed>`` runs): the tuned keys, each setting's
    scores (a run's mean validation score over its curve, as the discrete study tunes) and the
    setting kept (the largest mean over seeds)."""
    return R.setting_scores(tuning_runs(tune_dir))


def tuning_runs(tune_dir: Path) -> list[R.Run]:
    """The finished runs below one method's tuning folder; refused if none, or several methods."""
    runs = [run for group in load([tune_dir]).values() for run in group]
    if not runs:
        raise FileNotFoundError(f"no runs below {tune_dir}")
    methods = {r.weighting for r in runs}
    if len(methods) != 1:
        raise ValueError(f"{tune_dir} tunes one method, got {sorted(methods)}")
    return runs


def tuning_table(tune_root: Path) -> list[str]:
    """Every method's tuning below ``tune_root`` (one folder per method): settings, runs, mean
    validation score, the one kept."""
    lines = ["", "## Tuning (navigation: the validation starts; point_mass: the tuning seeds' own episodes)", ""]
    for folder in sorted(p for p in Path(tune_root).iterdir() if p.is_dir()):
        runs = tuning_runs(folder)
        tuned, scores, best = R.setting_scores(runs)
        seeds, method_name = sorted({r.seed for r in runs}), runs[0].weighting
        head = "| " + " | ".join(tuned) + " | runs | mean validation score | kept |"
        lines += [f"{method_name}: {', '.join(tuned)} (seeds {', '.join(map(str, seeds))})", "", head]
        lines.append("|" + "---|" * (len(tuned) + 3))
        for key in sorted(scores):
            cells = [*map(str, key), str(len(scores[key])), f"{np.mean(scores[key]):.3f}", "yes" if key == best else ""]
            lines += ["| " + " | ".join(cells) + " |"]
        lines.append("")
    return lines


FINISHED = re.compile(r"after (\d+) frames, (\d+) s(?: \(resumed at (\d+) frames\))?$")


def ms_per_frame(run: R.Run) -> float | None:
    """A run's wall time per environment step in ms: the seconds its log (``<folder>.log``, beside
    its folder, as the study writes it) prints on its last line over the frames run in that
    process (from the resumed checkpoint's frames, if it resumed); None without that log line."""
    log = run.folder.with_name(run.folder.name + ".log") if run.folder is not None else None
    lines = log.read_text().splitlines() if log is not None and log.is_file() else []
    found = FINISHED.search(lines[-1]) if lines else None
    if found is None:
        return None
    frames, seconds, resumed = int(found[1]), int(found[2]), int(found[3] or 0)
    return 1000.0 * seconds / (frames - resumed)


def cost_lines(by_method: dict[str, list[R.Run]]) -> list[str]:
    """Each method's wall time per environment step (median and range over its runs), for the
    methods whose every run has its log line; nothing if none has."""
    costs = {name: [ms_per_frame(r) for r in runs] for name, runs in sorted(by_method.items())}
    costs = {name: c for name, c in costs.items() if None not in c}
    if not costs:
        return []
    lines = ["", "Wall time per environment step (each run's seconds over its frames, evaluations and",
             "updates included; ms, median [min, max] over runs; the study runs two at a time):", ""]  # fmt: skip
    return lines + [f"- {name}: {np.median(c):.1f} [{min(c):.1f}, {max(c):.1f}]" for name, c in costs.items()]


BEST_SCORE = {"navigation": 1.0, "point_mass": 1000.0}  # success rate; dm_control's return bound
SCORE_LABEL = {"navigation": "test success rate", "point_mass": "evaluation return"}


def stalled(run: R.Run) -> bool:
    """A run that scored at most 1% of its task's best score at every evaluation of the budget's
    second half: it never started (on navigation, 0 success: a policy that stopped moving, no
    collision, no goal, see docs/continuous.md; on point_mass a return of at most 10 of 1,000:
    the mass never held at the target)."""
    if run.learner not in BEST_SCORE:
        raise ValueError(f"no best score known for the task {run.learner!r}: one of {sorted(BEST_SCORE)}")
    return bool((run.success[len(run.success) // 2 :] <= 0.01 * BEST_SCORE[run.learner]).all())


def relapsed(run: R.Run, threshold: float) -> bool | None:
    """Whether a run that reached ``threshold`` later scored under a tenth of it (lost what it had
    learned: on point_mass, the target); None if it never reached it."""
    reached = np.flatnonzero(run.success >= threshold)
    return None if not len(reached) else bool((run.success[reached[0] :] < 0.1 * threshold).any())


def relapse_lines(by_method: dict[str, list[R.Run]], label: str, threshold: float) -> list[str]:
    """Per method, how many of the runs that reached ``threshold`` :func:`relapsed`."""
    lines = ["", f"Runs that reached {label} and later scored under a tenth of it, of those that reached it:", ""]
    for name, runs in sorted(by_method.items()):
        fell = [f for f in (relapsed(r, threshold) for r in runs) if f is not None]
        lines.append(f"- {name}: {sum(fell)} of {len(fell)}")
    return lines


def report(by_method: dict[str, list[R.Run]], out: Path, threshold: float, reps: int = 2000, *,
           relative: bool = False, tune_root: Path | None = None) -> Path:  # fmt: skip
    """``continuous.md``, ``continuous_curves.csv`` and ``continuous.png`` in ``out``: per method
    the area, frames to the thresholds and the final score (IQM [95%] over seeds), the runs that
    :func:`stalled`; each method's area minus TD3's, the full EBNN-TD3 minus its ablation, EBNN-TD3
    minus each baseline on its theory; with ``relative`` the thresholds are TD3's final score and
    ``threshold`` times it, and the frames to TD3's final score are a ratio to TD3's own; the runs
    that reached the lower threshold and :func:`relapsed`; the :func:`cost_lines`; with
    ``tune_root`` the tuning tables."""
    out.mkdir(parents=True, exist_ok=True)
    if relative and "TD3" not in by_method:
        raise ValueError("a threshold relative to TD3's final score needs TD3's runs")
    final = {name: R.scores(runs, window=1).final for name, runs in by_method.items()}
    thresholds = thresholds_for(by_method, threshold, relative)  # TD3's final rounded: a mean of 0.8s is 0.80...02
    heads = " | ".join(f"frames to {t}" for t in thresholds)
    lines = [f"| method | seeds | area | {heads} | final score | stalled |", "|---" * (5 + len(thresholds)) + "|"]
    areas, frames_to = {}, {}
    for name, runs in sorted(by_method.items()):
        areas[name] = R.scores(runs, window=1).area
        cells = []
        for label, t in thresholds.items():
            to = [R.run_episodes_to(r, t, 1) for r in runs]
            frames_to[name, label] = np.array([f for f, _ in to])
            cells.append(R.fmt_episodes(R.estimate(R.iqm, frames_to[name, label], reps=reps), sum(c for _, c in to)))
        lines.append(f"| {name} | {len(runs)} | {R.estimate(R.iqm, areas[name], reps=reps)} | {' | '.join(cells)} | "
                     f"{R.estimate(R.iqm, final[name], reps=reps).fmt(2)} | {sum(map(stalled, runs))} |")  # fmt: skip
    others = sorted(name for name in areas if name != "TD3")
    if "TD3" in areas and others:
        lines += ["", "Area minus TD3's (IQM difference, joint 95% interval):", ""]
        for name, area in sorted(areas.items()):
            if name != "TD3":
                diff = R.estimate(lambda a, b: R.iqm(a) - R.iqm(b), area, areas["TD3"], reps=reps)
                lines.append(f"- {name}: {diff}")
    ablations = [(name, name.replace(ABLATION, "")) for name in others if ABLATION in name]
    if any(full in areas for _, full in ablations):
        lines += [
            "",
            "The action slopes' part: the area with them minus without (the ablation, state slopes only):",
            "",
        ]
        for ablation, full in ablations:
            if full in areas:
                diff = R.estimate(lambda a, b: R.iqm(a) - R.iqm(b), areas[full], areas[ablation], reps=reps)
                lines.append(f"- {full}: {diff}")
    rivals = [(ebnn, b) for ebnn in others if ebnn.startswith("EBNN-TD3, ") for b in others
              if b.startswith(BASELINES) and b.split(", ")[-1] == ebnn.split(", ")[-1]]  # fmt: skip
    if rivals:
        lines += [
            "",
            "EBNN-TD3's area minus each baseline's on the same theory (IQM difference, joint 95% interval):",
            "",
        ]
        for ebnn, rival in rivals:
            diff = R.estimate(lambda a, b: R.iqm(a) - R.iqm(b), areas[ebnn], areas[rival], reps=reps)
            lines.append(f"- {ebnn} minus {rival}: {diff}")
    if relative and others:
        label = next(iter(thresholds))
        lines += ["", f"Frames to {label} over TD3's own (IQM ratio, joint 95% interval; the goal <= 0.33;",
                  "censored runs count at the budget, so a ratio with censored runs is a bound):", ""]  # fmt: skip
        for name in sorted(areas):
            if name != "TD3":
                ratio = R.estimate(lambda a, b: R.iqm(a) / R.iqm(b), frames_to[name, label], frames_to["TD3", label],
                                   reps=reps)  # fmt: skip
                lines.append(f"- {name}: {ratio.fmt(2)}")
    lines += relapse_lines(by_method, *list(thresholds.items())[-1])  # the lower threshold
    lines += cost_lines(by_method)
    if tune_root is not None:
        lines += tuning_table(tune_root)
    with atomic_write(out / "continuous.md") as f:
        f.write("\n".join(lines) + "\n")
    with atomic_write(out / "continuous_curves.csv", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "task", "theory_size", "seed", "frames", "score"])
        for name, runs in sorted(by_method.items()):
            for r in sorted(runs, key=lambda r: r.seed):
                writer.writerows(
                    [name, r.learner, r.theory_size, r.seed, int(x), y] for x, y in zip(r.episodes, r.success)
                )
    plot(by_method, out / "continuous.png", thresholds, reps)
    return out / "continuous.md"


def plot(by_method: dict[str, list[R.Run]], path: Path, thresholds: dict[str, float], reps: int) -> None:
    """Every method's IQM curve over seeds with its 95% band (the weak theory and the ablation
    dashed), the thresholds dotted and named, the legend below the axes where it hides no curve."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.8, 5.2))
    for i, (name, runs) in enumerate(sorted(by_method.items())):
        c = R.aggregate(runs, window=1, reps=reps)
        color = "0.2" if name == "TD3" else plt.get_cmap("tab10")(i)
        style = "--" if (ABLATION in name or name.endswith(", theory 64")) else "-"
        width = 2.5 if name == "TD3" else 1.6
        ax.plot(c.episodes, c.iqm, style, color=color, lw=width, label=f"{name} ({c.seeds} seeds)")
        ax.fill_between(c.episodes, c.low, c.high, color=color, alpha=0.10)
    for label, value in thresholds.items():
        ax.axhline(value, color="0.5", ls=":", lw=1)
        ax.annotate(label, (1.0, value), xycoords=("axes fraction", "data"), xytext=(-3, 2), textcoords="offset points",
                    ha="right", va="bottom", fontsize=7, color="0.35")  # fmt: skip
    task = sorted({r.learner for runs in by_method.values() for r in runs})
    ax.set_xlabel("environment steps (frames)")
    ax.set_ylabel(f"{' / '.join(SCORE_LABEL.get(t, 'score') for t in task)} (IQM over seeds)")
    ax.set_title(f"{', '.join(task)}: EBNN-TD3 against TD3 (bands: 95% intervals)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    fig.tight_layout()
    save_figure(fig, path)


def load_curves(path: Path) -> dict[str, list[R.Run]]:
    """The runs of a committed ``continuous_curves.csv`` (method, task, theory, seed, frames, score), by method."""
    points: dict[tuple, list] = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            key = (r["method"], r["task"], int(r["theory_size"]), int(r["seed"]))
            points.setdefault(key, []).append((int(r["frames"]), float(r["score"])))
    out: dict[str, list[R.Run]] = {}
    for (name, task, size, seed), rows in sorted(points.items()):
        frames, score = map(np.array, zip(*sorted(rows)))
        out.setdefault(name, []).append(R.Run(task, name, size, seed, frames, score))
    return out


def thresholds_for(by_method: dict[str, list[R.Run]], threshold: float, relative: bool) -> dict[str, float]:
    """The report's thresholds: TD3's final score and ``threshold`` times it, or ``threshold`` itself."""
    if not relative:
        return {f"{threshold:g}": threshold}
    td3_final = round(R.iqm(R.scores(by_method["TD3"], window=1).final), 9)
    return {f"TD3's final ({td3_final:.2f})": td3_final, f"{threshold:g} x TD3's final": threshold * td3_final}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="*")
    parser.add_argument("--out")
    parser.add_argument("--threshold", type=float, default=0.8)
    parser.add_argument("--relative-threshold", type=float, default=None,
                        help="thresholds TD3's final score and this fraction of it")  # fmt: skip
    parser.add_argument("--tuning", help="the tuning runs' folder (one folder per method): their table")
    parser.add_argument("--kept", help="one method's tuning folder: print its kept setting as overrides")
    parser.add_argument("--write", type=Path, help="with --kept: the task's config file to write the kept values into")
    parser.add_argument("--plot-curves", type=Path, help="a committed continuous_curves.csv: its figure, into --out")
    args = parser.parse_args(argv)
    if args.kept:
        tuned, _, best = kept(Path(args.kept))
        for key, value in zip(tuned, best) if args.write else ():
            set_value(args.write, key, value)
        print(" ".join(f"{k}={v}" for k, v in zip(tuned, best)))
        return
    if args.plot_curves:
        if not args.out:
            parser.error("--plot-curves needs --out")
        by_method = load_curves(args.plot_curves)
        relative = args.relative_threshold is not None
        threshold = args.relative_threshold if relative else args.threshold
        plot(by_method, Path(args.out) / "continuous.png", thresholds_for(by_method, threshold, relative), 2000)
        return
    if not args.run_dirs or not args.out:
        parser.error("give RUN_DIR ... and --out (or --kept TUNE_DIR)")
    relative = args.relative_threshold is not None
    threshold = args.relative_threshold if relative else args.threshold
    md = report(load(args.run_dirs), Path(args.out), threshold, relative=relative,
                tune_root=Path(args.tuning) if args.tuning else None)  # fmt: skip
    print(md.read_text())


if __name__ == "__main__":
    main()
