"""Recordings of EBNN runs for the rerun viewer: a TorchRL ``Logger`` and ``log_explanation``.

Entity tree (the default blueprint mounts it):

* ``arena/...`` — the task's static picture, drawn by the task (``envs.picture.log_arena``);
* ``episode/observed`` (path), ``episode/predicted`` (post-facto predicted next positions, with
  lines from each observed next position), ``episode/slope`` (``∂Q(s_t, a_t)/∂(x, y)`` arrows);
* ``explanation/{accuracy,slope_weight,value_target,q_value}`` per step;
* ``metrics/...`` scalars, ``log`` text.

Timelines: ``env_step`` (environment steps across the run, the default), ``episode``, ``step``
(within an episode) and ``update`` (the logger's default for scalars).

Nothing here knows the task: its picture is the task's own, and the local-view-to-world map comes
in as an argument, so any TorchRL env with a 2-D picture can be recorded.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Callable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import Logger

from ebnn_rl import keys
from ebnn_rl.io import flatten

APP_ID = "ebnn_rl"


def default_blueprint(size: float = 1.0) -> rrb.Blueprint:
    """A 2-D view of the arena beside time series of the explanation and of the metrics, and the log."""
    bounds = rrb.VisualBounds2D(x_range=[-size * 1.1, size * 1.1], y_range=[-size * 1.1, size * 1.1])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/", contents=["/arena/**", "/episode/**"], name="arena", visual_bounds=bounds),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/explanation", name="explanation (per step)"),
                rrb.TimeSeriesView(origin="/metrics", name="metrics"),
                rrb.TextLogView(origin="/log", name="log"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="env_step"),
        collapse_panels=True,
    )


class RerunLogger(Logger):
    """A TorchRL ``Logger`` writing one ``.rrd`` file, ``<log_dir>/<exp_name>.rrd``.

    ``log_scalar(name, value, step)`` puts ``value`` under ``metrics/<name>`` at ``step`` of the
    timeline ``timeline`` (default ``"update"``); ``shutdown`` flushes and closes the file.
    ``recording`` is the underlying ``rerun.RecordingStream``, for :func:`log_explanation`.
    """

    def __init__(self, exp_name: str, log_dir: str, *, timeline: str = "update", arena_size: float = 1.0):
        self.timeline = timeline
        self._arena_size = arena_size
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    @property
    def path(self) -> str:
        return os.path.join(self.log_dir, f"{self.exp_name}.rrd")

    def _create_experiment(self) -> rr.RecordingStream:
        os.makedirs(self.log_dir, exist_ok=True)
        recording = rr.RecordingStream(APP_ID, recording_id=str(uuid.uuid4()))
        recording.save(self.path, default_blueprint=default_blueprint(self._arena_size))
        return recording

    @property
    def recording(self) -> rr.RecordingStream:
        return self.experiment

    @contextlib.contextmanager
    def _at(self, step: int | None, timeline: str | None = None):
        """Logs inside the block at ``step`` of ``timeline`` (default: the logger's), then takes that
        timeline off the stream again: a step given here never leaks into later rows (rerun's
        ``set_time`` is sticky) such as :func:`log_explanation`'s."""
        if step is None:
            yield
            return
        name = timeline or self.timeline
        self.experiment.set_time(name, sequence=int(step))
        try:
            yield
        finally:
            self.experiment.disable_timeline(name)

    def log_scalar(self, name: str, value: float, step: int | None = None, *, timeline: str | None = None) -> None:
        with self._at(step, timeline):
            self.experiment.log(f"metrics/{name}", rr.Scalars(float(value)))

    def log_str(self, name: str, value: str, step: int | None = None) -> None:
        with self._at(step):
            self.experiment.log("log", rr.TextLog(f"{name}: {value}"))

    def log_hparams(self, cfg) -> None:
        from omegaconf import DictConfig, OmegaConf

        flat = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
        text = "\n".join(f"{k}: {v}" for k, v in flatten(flat).items())
        self.experiment.log("hparams", rr.TextDocument(text), static=True)

    def log_histogram(self, name: str, data: Sequence, **kwargs) -> None:
        """``data`` binned with ``numpy.histogram(bins=kwargs.get("bins", 20))``: a bar chart whose
        abscissa holds each bin's left edge and whose widths the bins' widths, so the edges survive."""
        counts, edges = np.histogram(np.asarray(data, dtype=np.float64), bins=kwargs.get("bins", 20))
        with self._at(kwargs.get("step")):
            self.experiment.log(f"histograms/{name}", rr.BarChart(counts, abscissa=edges[:-1], widths=np.diff(edges)))

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs) -> None:
        """``video [T, C, H, W]`` or ``[N, T, C, H, W]`` (TorchRL's layout): frame ``t`` of clip ``n`` goes
        to ``videos/<name>`` (``videos/<name>/<n>`` for ``N > 1``) at ``frame = t`` and at ``step`` of the
        logger's timeline, so clips logged at different steps are kept apart."""
        frames = torch.as_tensor(video)
        if frames.ndim == 4:
            frames = frames[None]
        if frames.ndim != 5 or frames.shape[2] not in (1, 3, 4):
            raise ValueError(
                f"video must be [T, C, H, W] or [N, T, C, H, W] with C in (1, 3, 4), got {tuple(frames.shape)}"
            )
        with self._at(step):
            for n, clip in enumerate(frames.permute(0, 1, 3, 4, 2).cpu().numpy()):
                entity = f"videos/{name}" if len(frames) == 1 else f"videos/{name}/{n}"
                for t, frame in enumerate(clip):
                    self.experiment.set_time("frame", sequence=t)
                    self.experiment.log(entity, rr.Image(frame))
            self.experiment.disable_timeline("frame")

    def shutdown(self, timeout: float | None = None) -> None:
        if self._service_shutdown:
            return
        self.experiment.flush()
        self.experiment.disconnect()
        self._service_shutdown = True

    def __repr__(self) -> str:
        return f"RerunLogger(exp_name={self.exp_name!r}, path={self.path!r})"


def get_logger(logger_type: str, log_dir: str, exp_name: str, **kwargs) -> Logger:
    """``"rerun"`` beside TorchRL's own loggers (``"csv"``, ``"tensorboard"``, ...)."""
    if logger_type == "rerun":
        return RerunLogger(exp_name, log_dir, **kwargs)
    from torchrl.record.loggers import get_logger as torchrl_get_logger

    return torchrl_get_logger(logger_type, log_dir, exp_name, **kwargs)


def log_explanation(
    recording: rr.RecordingStream,
    episode: TensorDictBase,
    *,
    index: int,
    first_step: int = 0,
    to_world: Callable[[np.ndarray], np.ndarray],
    position_jacobian: Callable[[np.ndarray], np.ndarray],
    q_value: torch.Tensor | None = None,
    q_slope: torch.Tensor | None = None,
    arrow_scale: float = 0.1,
) -> None:
    """One explained episode ``[T]`` on timelines ``episode`` (= ``index``), ``step`` (within the
    episode) and ``env_step`` (``first_step + step``, across the run: the default timeline).

    ``to_world(observation [T, d]) -> pose [T, ≥2]`` maps observations to world positions;
    ``position_jacobian(observation [T, d]) -> [T, d, 2]`` is ``∂s/∂(x, y)``, so the slope of
    Q with respect to the position is ``∂Q/∂s · ∂s/∂(x, y)`` (chain rule). ``q_value [T]`` and
    ``q_slope [T, d]`` are ``Q(s_t, a_t)`` and ``∂Q(s_t, a_t)/∂s`` under the current learner.
    """
    obs = episode.get(keys.OBSERVATION).detach().cpu().numpy()
    nxt = episode.get(("next", keys.OBSERVATION)).detach().cpu().numpy()
    predicted = episode.get(keys.PREDICTED_OBSERVATION).detach().cpu().numpy()
    observed_xy = to_world(np.concatenate([obs, nxt[-1:]]))[:, :2]
    predicted_xy = to_world(predicted)[:, :2]
    T = len(obs)
    recording.set_time("episode", sequence=int(index))
    recording.set_time("env_step", sequence=int(first_step))
    recording.log("episode/observed", rr.LineStrips2D([observed_xy], colors=[[40, 80, 200]], radii=0.008))
    recording.log("episode/observed/points", rr.Points2D(observed_xy, radii=0.015, colors=[[40, 80, 200]]))
    pairs = np.stack([observed_xy[1:], predicted_xy], axis=1)
    recording.log("episode/predicted", rr.Points2D(predicted_xy, radii=0.02, colors=[[240, 120, 0]]))
    recording.log("episode/predicted/error", rr.LineStrips2D(list(pairs), colors=[[240, 120, 0]], radii=0.006))
    if q_slope is not None:
        jac = position_jacobian(obs)  # [T, d, 2]
        slope_xy = np.einsum("td,tdk->tk", q_slope.detach().cpu().numpy(), jac)
        recording.log(
            "episode/slope",
            rr.Arrows2D(origins=observed_xy[:-1], vectors=arrow_scale * slope_xy, colors=[[200, 40, 160]], radii=0.004),
        )
    series = {
        "accuracy": episode.get(keys.ACCURACY, None),
        "slope_weight": episode.get(keys.SLOPE_WEIGHT, None),
        "value_target": episode.get(keys.VALUE_TARGET, None),
        "q_value": q_value,
    }
    _series_styles(recording)
    steps = rr.TimeColumn("step", sequence=np.arange(T))
    episode_column = rr.TimeColumn("episode", sequence=np.full(T, int(index)))
    env_steps = rr.TimeColumn("env_step", sequence=int(first_step) + np.arange(T))
    for name, values in series.items():
        if values is None:
            continue
        column = values.detach().cpu().reshape(T).double().numpy()
        recording.send_columns(
            f"explanation/{name}",
            indexes=[episode_column, steps, env_steps],
            columns=rr.Scalars.columns(scalars=column),
        )


# one colour per explanation series (the viewer's defaults gave two of them the same one)
SERIES_COLORS = {"accuracy": [31, 119, 180], "slope_weight": [255, 127, 14], "value_target": [44, 160, 44],
                 "q_value": [214, 39, 40]}  # fmt: skip


_STYLED: set[str] = set()  # the recordings whose series styles are logged


def _series_styles(recording: rr.RecordingStream) -> None:
    """Each ``explanation/*`` series' colour and name, static, once per recording."""
    if recording.get_recording_id() in _STYLED:
        return
    _STYLED.add(recording.get_recording_id())
    for name, color in SERIES_COLORS.items():
        recording.log(f"explanation/{name}", rr.SeriesLines(colors=[color], names=[name]), static=True)
