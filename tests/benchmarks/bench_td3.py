"""One critic update of TorchRL's TD3 recipe with EBNN swapped in (``EBNNTD3Loss``), against
TorchRL's own TD3 critic update, side by side in one run: each method's cost.

    python tests/benchmarks/bench_td3.py [--batch 256] [--threads 1] [--repeats 100] [--compile]

Both are ``recipes/td3_ebnn.py``'s critic step: ``replay_buffer.sample()`` (``RandomSampler``),
``value_loss``, Adam, on the same networks (MLP 64-64 tanh actor and twin critics) and the same
stored episodes of the continuous navigation task (explained and LOB*-weighted as they were
written). EBNN's adds the slope targets (the target actor and critics' input gradient at the
next states) and the Tangent Prop term (``∂Q_i/∂s``, ``∂Q_i/∂a``: a double backward). The
explanation itself is paid once per stored step, on write; its cost per step is printed too.
Each is timed with ``TD3Loss``'s ``vmap`` over the twin critics (its default) and with its
``deactivate_vmap=True`` loop (the slope term's critic calls follow the same switch), and with
``--compile`` under ``torch.compile`` as well (TorchRL's TD3 recipe's ``compile`` flag). The config
is the recipe's own (``recipes/config/td3/``, its default task and method), so the two cannot drift apart.
"""

from __future__ import annotations

import argparse
import time

import torch
from _timing import timed
from bench_train import CONFIG
from hydra import compose, initialize_config_dir
from torchrl.collectors import Collector
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.objectives import TD3Loss

from ebnn_rl import AccuracyWeighting, EBNNTD3Loss, StateActionExplainer, StateActionModel
from ebnn_rl.functional import value_checks
from envs.navigation import ANGLE_DIMS
from envs.transitions import collect_continuous_transitions
from recipes.td3_ebnn import make_env, make_td3_agent


def recipe_config():
    """``recipes/td3_ebnn.py``'s own config (navigation, its networks), so the benchmark cannot
    drift from the recipe it times; broader exploration noise to fill the buffer."""
    with initialize_config_dir(config_dir=str(CONFIG / "td3"), version_base="1.3"):
        return compose("td3_ebnn", overrides=["exploration.sigma=0.3"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--compile", action="store_true", help="also time the critic step under torch.compile")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = recipe_config()
    spec = Bounded(-1.0, 1.0, (2,))
    collector = Collector(make_env(cfg, 0), None, frames_per_batch=2000, total_frames=2000)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    theory = StateActionModel(4, 2, [64, 64], angle_dims=ANGLE_DIMS).fit(
        collect_continuous_transitions(1024), steps=500
    )
    explain = Compose(StateActionExplainer(theory, max_prediction_error=1.0), AccuracyWeighting("uniform"))
    start = time.perf_counter()
    explained = explain(data.clone())
    per_step = (time.perf_counter() - start) / data.numel()

    def update(ebnn: bool, variant: str):
        actor, critic, _ = make_td3_agent(cfg, spec, 4)
        kwargs = dict(action_spec=spec, loss_function="l2", deactivate_vmap=variant == "loop")
        loss = EBNNTD3Loss(actor, critic, slope_coef=0.1, **kwargs) if ebnn else TD3Loss(actor, critic, **kwargs)
        loss.make_value_estimator(gamma=0.99)
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=args.batch)
        rb.extend(explained if ebnn else data)
        optim = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=3e-4)

        def critic_step(sampled):  # what TorchRL's TD3 recipe compiles: the loss, backward and step
            q_loss, _ = loss.value_loss(sampled)
            q_loss.backward()
            optim.step()
            optim.zero_grad(set_to_none=False)

        compiled = torch.compile(critic_step) if variant == "compiled" else critic_step
        return lambda: compiled(rb.sample())

    # TorchRL's vmap over the twin critics, its `deactivate_vmap=True` loop over them, and (with
    # --compile) the vmap's step under torch.compile, as TorchRL's TD3 recipe's `compile` flag
    variants = ("vmap", "loop", "compiled") if args.compile else ("vmap", "loop")
    steps, failed = {}, {}
    for name in ("TD3", "EBNN-TD3"):
        for variant in variants:
            step = update(name == "EBNN-TD3", variant)
            try:
                step()  # builds (and for "compiled" compiles) it before any timing
                steps[name, variant] = step
            except Exception as error:  # a variant that cannot run is reported, not timed
                failed[name, variant] = f"{type(error).__name__}: {str(error).splitlines()[0][:120]}"
    if ("EBNN-TD3", "vmap") in steps:  # the loss's boundary value checks (NaN, ranges) switched off
        checked = steps["EBNN-TD3", "vmap"]

        def unchecked(step=checked):
            with value_checks("never"):
                step()

        steps["EBNN-TD3", "vmap, no value checks"] = unchecked
    times = {key: [] for key in steps}
    for _ in range(5):  # interleaved rounds: a loaded machine slows all alike
        for key, step in steps.items():
            times[key].append(timed(step, args.repeats // 5))
    t = {key: sorted(v)[len(v) // 2] for key, v in times.items()}
    print(f"critic update, batch {args.batch}, {args.threads} thread(s), median of interleaved rounds:")
    for variant in variants:
        cells = [f"{name} {1e3 * t[name, variant]:7.2f} ms" if (name, variant) in t else f"{name} failed"
                 for name in ("TD3", "EBNN-TD3")]  # fmt: skip
        ratio = f" ({t['EBNN-TD3', variant] / t['TD3', variant]:.2f}x TD3)" if ("EBNN-TD3", variant) in t else ""
        print(f"  {variant:9s} " + ", ".join(cells) + ratio)
    for variant in variants[1:]:
        ratios = [
            f"{name} {t[name, variant] / t[name, 'vmap']:.2f}x" for name in ("TD3", "EBNN-TD3") if (name, variant) in t
        ]
        print(f"  {variant} / vmap: " + ", ".join(ratios))
    if ("EBNN-TD3", "vmap, no value checks") in t:
        off, on = t["EBNN-TD3", "vmap, no value checks"], t["EBNN-TD3", "vmap"]
        print(
            f"  EBNN-TD3 vmap with value checks off (value_checks('never')): {1e3 * off:.2f} ms; the checks' share "
            f"{(on - off) / on:.0%}"
        )
    for key, why in failed.items():
        print(f"  {key[0]} {key[1]} could not run: {why}")
    print(f"  explanation on write: {1e3 * per_step:.3f} ms per stored step ({data.numel()} steps)")


if __name__ == "__main__":
    main()
