"""One critic update of TorchRL's TD3 recipe with EBNN swapped in (``EBNNTD3Loss``), against
TorchRL's own TD3 critic update, side by side in one run (issue 28: each method's cost).

    python tests/benchmarks/bench_td3.py [--batch 256] [--threads 1] [--repeats 100]

Both are ``recipes/td3_ebnn.py``'s critic step: ``replay_buffer.sample()`` (``RandomSampler``),
``value_loss``, Adam, on the same networks (MLP 64-64 tanh actor and twin critics) and the same
stored episodes of the continuous navigation task (explained and LOB*-weighted as they were
written). EBNN's adds the slope targets (the target actor and critics' input gradient at the
next states) and the Tangent Prop term (``∂Q_i/∂s``, ``∂Q_i/∂a``: a double backward). The
explanation itself is paid once per stored step, on write; its cost per step is printed too.
"""

from __future__ import annotations

import argparse
import time

import torch
from _timing import timed
from omegaconf import OmegaConf
from torchrl.collectors import Collector
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.objectives import TD3Loss

from ebnn_rl import AccuracyWeighting, EBNNTD3Loss, StateActionExplainer, StateActionModel
from envs.navigation import ANGLE_DIMS
from envs.transitions import collect_continuous_transitions
from recipes.td3_ebnn import make_env, make_td3_agent

CFG = OmegaConf.create({"env": {"name": "navigation", "max_episode_steps": None}, "exploration": {"sigma": 0.3},
                        "network": {"hidden_sizes": [64, 64], "activation": "tanh"}})  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (2,))
    collector = Collector(make_env(CFG, 0), None, frames_per_batch=2000, total_frames=2000)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    theory = StateActionModel(4, 2, [64, 64], angle_dims=ANGLE_DIMS).fit(
        collect_continuous_transitions(1024), steps=500
    )
    explain = Compose(StateActionExplainer(theory, max_prediction_error=1.0), AccuracyWeighting("uniform"))
    start = time.perf_counter()
    explained = explain(data.clone())
    per_step = (time.perf_counter() - start) / data.numel()

    def update(ebnn: bool):
        actor, critic, _ = make_td3_agent(CFG, spec, 4)
        kwargs = dict(action_spec=spec, loss_function="l2")
        loss = EBNNTD3Loss(actor, critic, slope_coef=0.1, **kwargs) if ebnn else TD3Loss(actor, critic, **kwargs)
        loss.make_value_estimator(gamma=0.99)
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=args.batch)
        rb.extend(explained if ebnn else data)
        optim = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=3e-4)

        def step():
            q_loss, _ = loss.value_loss(rb.sample())
            optim.zero_grad()
            q_loss.backward()
            optim.step()

        return step

    td3, ebnn = update(False), update(True)
    times = {"TD3": [], "EBNN-TD3": []}
    for _ in range(5):  # interleaved rounds: a loaded machine slows both alike
        times["TD3"].append(timed(td3, args.repeats // 5))
        times["EBNN-TD3"].append(timed(ebnn, args.repeats // 5))
    t_td3, t_ebnn = (sorted(v)[len(v) // 2] for v in times.values())
    print(f"critic update, batch {args.batch}, {args.threads} thread(s), median of interleaved rounds:")
    print(f"  TD3       {1e3 * t_td3:7.2f} ms")
    print(f"  EBNN-TD3  {1e3 * t_ebnn:7.2f} ms   ({t_ebnn / t_td3:.2f}x TD3)")
    print(f"  explanation on write: {1e3 * per_step:.3f} ms per stored step ({data.numel()} steps)")


if __name__ == "__main__":
    main()
