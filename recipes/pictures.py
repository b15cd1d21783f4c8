"""A run directory as pictures, for a machine without a display: the test success curve (from
``metrics.csv``) and one episode's explanation read back from the run's ``.rrd`` through rerun's
own reader (``rerun.chunk.RrdReader``): the arena, the observed path against the theory's
post-facto predicted next positions, the slope arrows ``∂Q/∂(x, y)``, and per step LOB*'s
accuracy ``c_t``, the slope weight ``C_t``, the value target ``Q̂_t`` and ``Q(s_t, a_t)``.

    python recipes/pictures.py RUN_DIR [--episode N] [--out DIR]   # default: the last episode, RUN_DIR/pictures

The recording itself opens in rerun's viewer: ``rerun RUN_DIR/ebnn.rrd`` (a desktop), or
``rerun --serve-web RUN_DIR/ebnn.rrd`` (its web viewer, in a browser).
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from recipes.outputs import pyplot, save_figure

SERIES = {  # entity under /explanation -> (label, colour): four distinct colours
    "accuracy": ("accuracy c_t (E2)", "tab:blue"),
    "slope_weight": ("slope weight C_t (LOB*, E3)", "tab:orange"),
    "value_target": ("value target Q̂_t (E4)", "tab:green"),
    "q_value": ("Q(s_t, a_t)", "tab:red"),
}


def read_recording(path: Path) -> dict:
    """Every row of the recording, by entity: ``{entity: [(episode or None, {column: value})]}``."""
    from rerun.chunk import RrdReader

    rows: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        columns = {name: batch.column(name).to_pylist() for name in batch.schema.names}
        episodes = columns.get("episode", [None] * chunk.num_rows)
        steps = columns.get("step", [None] * chunk.num_rows)
        for i in range(chunk.num_rows):
            rows[chunk.entity_path].append((episodes[i], steps[i], {k: v[i] for k, v in columns.items()}))
    return rows


def explained_episodes(rows: dict) -> list[int]:
    return sorted({e for e, _, _ in rows.get("/episode/observed", []) if e is not None})


def episode_rows(rows: dict, entity: str, episode: int) -> list[tuple]:
    return sorted(((s, r) for e, s, r in rows.get(entity, []) if e == episode), key=lambda x: x[0] or 0)


def one(rows: dict, entity: str, column: str, episode: int | None = None):
    """The single value of ``column`` logged at ``entity`` (for ``episode``, or static)."""
    found = [r[column] for e, _, r in rows.get(entity, []) if (episode is None or e == episode) and column in r]
    if len(found) != 1:
        raise ValueError(f"the recording holds {len(found)} rows of {entity} ({column}) for episode {episode}, not one")
    return found[0]


def plot_episode(rows: dict, episode: int, path: Path) -> Path:
    """The arena with the episode's observed and predicted steps and its slopes, beside its
    per-step explanation series."""
    plt = pyplot()
    from matplotlib.patches import Circle, Rectangle

    fig, (arena, series) = plt.subplots(1, 2, figsize=(11, 5.8), gridspec_kw={"width_ratios": [1, 1.2]})
    (walls,) = one(rows, "/arena/walls", "LineStrips2D:strips")
    walls = np.array(walls)
    arena.plot(walls[:, 0], walls[:, 1], color="0.35", lw=2)
    (centre,), (half,) = (
        one(rows, "/arena/obstacle", "Boxes2D:centers"),
        one(rows, "/arena/obstacle", "Boxes2D:half_sizes"),
    )
    arena.add_patch(Rectangle(np.subtract(centre, half), 2 * half[0], 2 * half[1], color="tab:brown", alpha=0.6,
                              label="obstacle"))  # fmt: skip
    (goal,), (radius, _) = (
        one(rows, "/arena/goal", "Ellipses2D:centers"),
        one(rows, "/arena/goal", "Ellipses2D:half_sizes")[0],
    )
    arena.add_patch(Circle(goal, radius, color="tab:green", alpha=0.35, label="goal"))
    (observed,) = one(rows, "/episode/observed", "LineStrips2D:strips", episode)
    observed = np.array(observed)
    predicted = np.array(one(rows, "/episode/predicted", "Points2D:positions", episode))
    arena.plot(observed[:, 0], observed[:, 1], "-o", color="tab:blue", ms=4, lw=1.5, label="observed steps")
    for (x0, y0), (x1, y1) in zip(observed[1:], predicted):
        arena.plot([x0, x1], [y0, y1], color="tab:orange", lw=1)
    arena.plot(predicted[:, 0], predicted[:, 1], "D", mfc="none", mec="tab:orange", ms=6,
               label="predicted next position (M_a), joined to the observed one")  # fmt: skip
    arena.plot(*observed[0], "*", color="tab:blue", ms=14, label="start")
    if any(e == episode for e, _, _ in rows.get("/episode/slope", [])):
        origins = np.array(one(rows, "/episode/slope", "Arrows2D:origins", episode))
        vectors = np.array(one(rows, "/episode/slope", "Arrows2D:vectors", episode))
        arena.quiver(origins[:, 0], origins[:, 1], vectors[:, 0], vectors[:, 1], color="tab:purple", angles="xy",
                     scale_units="xy", scale=1, width=0.006, label="slope ∂Q/∂(x, y)")  # fmt: skip
    size = np.abs(walls).max() * 1.05
    arena.set(xlim=(-size, size), ylim=(-size, size), aspect="equal", title=f"episode {episode}: the explanation")
    arena.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, fontsize=7, frameon=False)
    for name, (label, colour) in SERIES.items():
        values = episode_rows(rows, f"/explanation/{name}", episode)
        if values:
            steps = [s for s, _ in values]
            series.plot(steps, [r["Scalars:scalars"][0] for _, r in values], "-o", ms=3, color=colour, label=label)
    series.axhline(0, color="0.8", lw=0.8)
    series.set(xlabel="step t of the episode", title="per step")
    series.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_success(metrics: Path, path: Path) -> Path:
    """The run's test success rate against its episodes."""
    plt = pyplot()
    with open(metrics) as f:
        rows = list(csv.DictReader(f))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([int(r["episode"]) for r in rows], [float(r["success_rate"]) for r in rows], "-o", ms=3)
    ax.set(xlabel="episode", ylabel="test success rate", ylim=(-0.02, 1.02), title=f"{metrics.parent.name}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv=None) -> list[Path]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a recipes/train.py run directory")
    parser.add_argument("--episode", type=int, help="the explained episode to draw (default: the last one recorded)")
    parser.add_argument("--out", type=Path, help="where the PNGs go (default: RUN_DIR/pictures)")
    args = parser.parse_args(argv)
    run, out = args.run_dir, args.out or args.run_dir / "pictures"
    metrics, recordings = run / "metrics.csv", sorted(run.glob("*.rrd"))
    if not metrics.exists():
        parser.error(f"{run} has no metrics.csv: not a recipes/train.py run directory")
    out.mkdir(parents=True, exist_ok=True)
    written = [plot_success(metrics, out / "success.png")]
    if not recordings:
        print(f"{run} holds no .rrd recording (logging.rerun=false): the success curve only")
    else:
        rows: dict = defaultdict(list)
        for recording in recordings:  # a resumed run continues in ebnn.1.rrd
            for entity, entity_rows in read_recording(recording).items():
                rows[entity] += entity_rows
        episodes = explained_episodes(rows)
        if not episodes:
            parser.error(f"{recordings[0]} holds no explained episode")
        episode = episodes[-1] if args.episode is None else args.episode
        if episode not in episodes:
            parser.error(
                f"--episode {episode} is not recorded; the recording holds episodes {episodes[0]}-{episodes[-1]}"
            )
        written.append(plot_episode(rows, episode, out / f"episode_{episode}.png"))
    for path in written:
        print(f"wrote {path}")
    return written


if __name__ == "__main__":
    main()
