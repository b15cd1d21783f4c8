"""The setting a tuning sweep kept, written into the config file it tunes.

    python recipes/studies/tuned.py multirun/tune_inductive
        # prints learner.inductive_neighbours=20 learner.ridge=0.1
    python recipes/studies/tuned.py --write multirun/tune_inductive
        # and writes them into config/learner/local_quadratic.yaml
    python recipes/studies/tuned.py --table recipes/results/model_based_tuning.md multirun/tune_dyna ...
        # every setting each sweep tried, with the one kept (the tables tests/test_reported_defaults.py reads)

With ``--write`` each kept value goes into the file that holds it for the runs' condition (a
``learner.*`` key into the chosen learner's group file, ``planner.*`` into the planner's, any
other into ``train.yaml``; :func:`recipes.studies.tuning.write_kept`), so the next step and the
reported runs compose it by default.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from ebnn_rl.io import atomic_write
from recipes.studies import common as R
from recipes.studies.tuning import CONFIG, parse_tables, write_kept


def choices(run: R.Run) -> dict:
    """The config groups a run composed (``{group: option}``), from its ``.hydra/hydra.yaml``."""
    hydra_yaml = Path(run.folder) / ".hydra" / "hydra.yaml"
    if not hydra_yaml.exists():
        raise FileNotFoundError(f"{hydra_yaml}: the run's config choices are needed to know which file a key lives in")
    return dict(yaml.safe_load(hydra_yaml.read_text())["hydra"]["runtime"]["choices"])


def write_tables(sweep_dirs: list[str], out: Path, against: Path | None = None) -> None:
    """One ``## Tuning: <sweep>`` section per sweep (its folder's name: the sweep file), each with
    :func:`recipes.studies.common.tuning_table`; a sweep with no runs is refused, never skipped.
    With ``against`` (another such file, e.g. the tables of record), a last section sets each
    table's kept setting beside the one kept there, with both scores."""
    lines = [f"# {out.stem.replace('_', ' ').capitalize()}", "",
             "Every setting each tuning sweep tried (validation starts, tuning seeds, never the test starts), the "
             "score a setting is kept by (the mean over its runs of each run's mean validation success over "
             "its curve) and the one kept."]  # fmt: skip
    command = f"python recipes/studies/tuned.py --table {out.name} SWEEP_DIR ..."
    if against is None:
        lines[-1] += " The sweep's config file holds the kept setting as its default."
    else:
        lines[-1] += (f" The config files hold the settings kept in {against.name} instead (the tuning of the runs "
                      "the reported results were made with); the last table sets the two side by side.")  # fmt: skip
        command += f" --against {against.name}"
    lines.append(f"Regenerate: `{command}`.")
    for sweep in map(Path, sweep_dirs):
        runs = R.load_runs([sweep])
        if not runs:
            raise FileNotFoundError(f"no runs (metrics.csv) below {sweep}")
        lines += ["", f"## Tuning: {sweep.name}", *R.tuning_table(runs)]
    if against is not None:
        lines += _against(parse_tables_text("\n".join(lines)), parse_tables(against), against)
    with atomic_write(out) as f:
        f.write("\n".join(lines) + "\n")


def parse_tables_text(text: str):
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".md", delete=False) as f:
        f.write(text)
    try:
        return parse_tables(Path(f.name))
    finally:
        Path(f.name).unlink()


def _against(here, there, path: Path) -> list[str]:
    """``| sweep | tuned | kept here (score) | kept in path (its score here) | the same |``."""
    rows = [
        "",
        f"## Kept here against {path.name}",
        "",
        f"| sweep | learner | kept here (score) | kept in {path.name} (its score here) | the same |",
        "|---|---|---|---|---|",
    ]
    theirs = {(t.section, t.caption.split(":")[0]): t for t in there}
    for table in here:
        other = theirs.get((table.section, table.caption.split(":")[0]))
        if other is None:
            raise ValueError(f"{path} has no table for {table.section} ({table.caption})")
        mine, score = table.kept, table.scores[tuple(table.kept.values())]
        its = tuple(other.kept[k] for k in table.keys)
        theirs_here = table.scores.get(its, float("nan"))
        same = "yes" if its == tuple(mine.values()) else "**no**"
        rows.append(
            f"| {table.section.removeprefix('Tuning: ')} | {table.caption.split(',')[0]} | {_setting(mine)} "
            f"({score:.3f}) | {_setting(other.kept)} ({theirs_here:.3f}) | {same} |"
        )
    return rows


def _setting(kept: dict) -> str:
    return ", ".join(f"{k.split('.')[-1]} {v}" for k, v in kept.items())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "sweep_dirs",
        nargs="+",
        help="a tuning sweep's directory (one learner and weighting); with --table, one or more",
    )
    parser.add_argument("--write", action="store_true", help="write the kept values into the config files")
    parser.add_argument("--config", type=Path, default=CONFIG, help="the config folder written (default: the recipes')")
    parser.add_argument("--table", type=Path, help="write every setting the sweeps tried, the kept one marked, here")
    parser.add_argument(
        "--against", type=Path, help="with --table: another tables file whose kept settings to set beside"
    )
    args = parser.parse_args(argv)
    if args.table:
        write_tables(args.sweep_dirs, args.table, args.against)
        return
    if len(args.sweep_dirs) != 1:
        parser.error("one tuning sweep at a time (or --table for several)")
    runs = R.load_runs(args.sweep_dirs)
    if not runs:
        parser.error(f"no runs (metrics.csv) below {args.sweep_dirs[0]}")
    kept = R.kept_setting(runs)
    if args.write:
        for line in write_kept(kept, choices(runs[0]), args.config / "train.yaml"):
            print(f"wrote {line}", flush=True)
    print(" ".join(f"{key}={value}" for key, value in kept.items()))


if __name__ == "__main__":
    main()
