"""One learner update of TorchRL's DQN recipe with EBNN swapped in, against TorchRL's own DQN
update, eager and under ``torch.compile``, side by side in one run.

    python tests/benchmarks/bench_update.py [--batch 128] [--threads 2] [--repeats 200]

Both updates are ``recipes/dqn_ebnn.py``'s: ``replay_buffer.sample()`` (TorchRL's
``RandomSampler``, or ``SliceSampler`` [16, 8] for EBNN's TD(λ)), the loss, Adam and
``HardUpdate``, on the same network (``AngleEncoding`` + MLP 64-64) and the same stored
episodes (explained and LOB*-weighted as they were written). EBNN's update also computes its
value and slope targets (E4, E5: the target network's values and input gradients at the next
states; ``autograd.grad`` eager, forward mode compiled) and the Tangent Prop term (``∂Q/∂s``:
double backward eager, forward mode compiled).
Sampling is timed inside the update, as the recipe pays it.
"""

from __future__ import annotations

import argparse

import torch
from _timing import timed
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.objectives import DQNLoss, HardUpdate, ValueEstimators

from ebnn_rl import AccuracyWeighting, ActionModels, EBNNLoss, ModelJacobianExplainer, WholeEpisodes
from envs import make_env
from envs.transitions import collect_transitions
from recipes.dqn_ebnn import make_dqn_model


def small_theory() -> ActionModels:
    """A quickly fitted theory (300 transitions, 300 steps): explanations to time, not to trust."""
    return ActionModels(4, 5, 12, angle_dims=(1, 3)).fit(collect_transitions(300, seed=0), steps=300)


def stored_data(frames: int) -> torch.Tensor:
    collector = Collector(lambda: make_env(seed=0), None, frames_per_batch=frames, total_frames=frames)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    return data


def make_update(ebnn: bool, data, theory, batch: int, sampler: str, compile_: bool):
    torch.manual_seed(0)
    model = make_dqn_model(make_env(seed=0).action_spec)
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(len(data)),
        sampler=SliceSampler(
            slice_len=8,
            traj_key=("collector", "traj_ids"),
            strict_length=False,
            output_layout="batch_time",
            cache_values=True,  # as the recipe: boundaries found once per write
        )
        if sampler == "slice"
        else RandomSampler(),
        batch_size=batch,
    )
    if ebnn:
        explain = Compose(ModelJacobianExplainer(theory, max_prediction_error=4.0), AccuracyWeighting("lob"))
        rb.append_transform(WholeEpisodes(explain), invert=True)
        loss = EBNNLoss(model, slope_coef=1.0, weighting="lob", delay_value=True)
        if sampler == "slice":
            loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.8, lmbda=0.7)
        else:
            loss.make_value_estimator(ValueEstimators.TD0, gamma=0.8)
    else:
        loss = DQNLoss(value_network=model, loss_function="l2", delay_value=True)
        loss.make_value_estimator(gamma=0.8)
    rb.extend(data.clone())
    updater = HardUpdate(loss, value_network_update_interval=50)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)

    def step(sample):
        out = loss(sample)
        total = sum(v for k, v in out.items() if k.startswith("loss"))
        optim.zero_grad()
        total.backward()
        optim.step()
        updater.step()
        return total.detach()

    step = torch.compile(step) if compile_ else step
    return lambda: step(rb.sample())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--frames", type=int, default=2000, help="stored transitions")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    theory = small_theory()
    data = stored_data(args.frames)
    cases = {
        "DQN, RandomSampler, TD(0)": (False, "random"),
        "EBNN, RandomSampler, TD(0) + slopes": (True, "random"),
        "EBNN, SliceSampler [16, 8], TD(λ) + slopes": (True, "slice"),
    }
    updates = {
        (name, compile_): make_update(e, data, theory, args.batch, sampler, compile_)
        for compile_ in (False, True)
        for name, (e, sampler) in cases.items()
    }
    for update in updates.values():  # compile (and warm up) every update before timing any
        for _ in range(5):
            update()
    times = {}
    for _ in range(3):  # interleaved rounds: the machine's load falls on every case alike
        for case, update in updates.items():
            times.setdefault(case, []).append(timed(update, args.repeats // 3))
    print(f"batch {args.batch}, {args.threads} threads, {len(data)} stored transitions; best of 3 interleaved rounds")
    print(ratio_table(times, "DQN, RandomSampler, TD(0)", list(cases)))


def ratio_table(times: dict, baseline: str, names: list[str]) -> str:
    """Each update's best time eager and compiled, and its ratio to the baseline's update in the
    same mode: eager against eager, compiled against compiled (never across modes)."""
    base = {mode: min(times[(baseline, mode)]) for mode in (False, True)}
    head = f"{'update':46s} {'eager ms':>9s} {'compiled ms':>12s} {'eager / DQN eager':>18s}"
    head += f" {'compiled / DQN compiled':>24s}"
    lines = [head]
    for name in names:
        eager, comp = min(times[(name, False)]), min(times[(name, True)])
        lines.append(
            f"{name:46s} {eager * 1e3:9.2f} {comp * 1e3:12.2f} {eager / base[False]:18.2f} {comp / base[True]:24.2f}"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
