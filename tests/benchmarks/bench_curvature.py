"""What curvature targets cost beside slopes only, side by side in one run: the explanation (E1
with the models' second derivatives: closed form for the paper's one-hidden-layer theory,
``torch.func`` for any model), the targets over stored episodes (E5 and its derivative through
the models), the local quadratic Q's fits with curvature rows, and the neural Q's update with the
curvature loss (a Hessian-vector product per step).

    python tests/benchmarks/bench_curvature.py [--batch 16384] [--threads 2] [--repeats 5]

Every ratio is curvature / slopes only, both measured in this run on the same data.
"""

from __future__ import annotations

import argparse

import torch
from _timing import timed
from tensordict import TensorDict
from torchrl.data import OneHot
from torchrl.modules import MLP, QValueActor

from ebnn_rl import keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.instance_q import LocalQuadraticQ
from ebnn_rl.models import ActionModels, AngleEncoding
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer

D, A = 4, 5


def episodes(n: int, T: int = 40, seed: int = 0) -> TensorDict:
    """``n`` transitions as back-to-back episodes of ``T`` steps, with random observations."""
    gen = torch.Generator().manual_seed(seed)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[T - 1 :: T] = True
    done[-1] = True
    s = torch.randn(n + 1, D, generator=gen)
    action = torch.nn.functional.one_hot(torch.randint(A, (n,), generator=gen), A)
    return TensorDict({"observation": s[:-1], "action": action,
                       "collector": {"traj_ids": torch.arange(n) // T},
                       "next": {"observation": s[1:], "reward": torch.randn(n, 1, generator=gen), "done": done,
                                "terminated": done.clone()}}, batch_size=[n])  # fmt: skip


def row(name: str, plain: float, curved: float, unit: str) -> None:
    print(f"{name:<48} {plain * 1e3:9.2f} {curved * 1e3:11.2f} ms {curved / plain:7.2f}x   {unit}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=16384)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    theory = ActionModels(D, A, 12, angle_dims=(1, 3))
    data = episodes(args.batch)
    print(f"threads {args.threads}; {args.batch:,} transitions (explanation, targets), medians of {args.repeats}")
    print(f"{'':<48} {'slopes':>9} {'+curvature':>11}    {'ratio':>7}")

    explain = {c: ModelJacobianExplainer(theory, max_prediction_error=4.0, curvature=c) for c in (False, True)}
    generic = {c: ModelJacobianExplainer(lambda s, a: theory(s, a), max_prediction_error=4.0, angle_dims=(1, 3),
                                         curvature=c) for c in (False, True)}  # fmt: skip
    times = [timed(lambda c=c: explain[c](data.clone(False)), args.repeats) for c in (False, True)]
    row("explanation, ActionModels (closed form)", *times, f"{args.batch:,} transitions")
    times = [timed(lambda c=c: generic[c](data.clone(False)), args.repeats) for c in (False, True)]
    row("explanation, any model (torch.func)", *times, f"{args.batch:,} transitions")

    explained = AccuracyWeighting("lob", curvature=True)(explain[True](data.clone(False)))
    q = LocalQuadraticQ(D, A, inductive_neighbours=20, ridge=0.1, feature_scale=torch.tensor([0.3, 1.0, 0.3, 1.0]),
                        angle_dims=(1, 3), curvature=True, cache_size=0)  # fmt: skip
    plain_q = LocalQuadraticQ(D, A, inductive_neighbours=20, ridge=0.1, angle_dims=(1, 3),
                              feature_scale=torch.tensor([0.3, 1.0, 0.3, 1.0]), cache_size=0)  # fmt: skip
    memory = explained[:4096]
    curv = torch.randn(len(memory), D, D)
    plain_q.add(memory["observation"], memory["action"], torch.randn(len(memory), 1), torch.randn(len(memory), D),
                memory[keys.SLOPE_WEIGHT])  # fmt: skip
    q.add(memory["observation"], memory["action"], torch.randn(len(memory), 1), torch.randn(len(memory), D),
          memory[keys.SLOPE_WEIGHT], curv + curv.mT, memory[keys.CURVATURE_WEIGHT])  # fmt: skip
    targets = explained[:4096]
    est = {c: TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=m.as_value_network(), curvature=c)
           for c, m in ((False, plain_q), (True, q))}  # fmt: skip
    times = [timed(lambda c=c: est[c](targets.clone(False)), args.repeats) for c in (False, True)]
    row("targets over stored episodes, local quadratic Q", *times, "4,096 transitions (a replay sweep)")
    queries = torch.randn(1, D)
    times = [timed(lambda m=m: m.evaluate(queries), 50) for m in (plain_q, q)]
    row("one action's values (acting), local quadratic Q", *times, "one observation, 4,096 instances")

    enc = AngleEncoding(D, (1, 3))
    mlp = MLP(in_features=6, out_features=A, num_cells=[64, 64], activation_class=torch.nn.Tanh)
    net = torch.nn.Sequential(enc, mlp)
    actor = QValueActor(net, in_keys=["observation"], spec=OneHot(A), action_space="one_hot")
    batch = explained[:128]
    for label, gradient in (("eager, double backward", "backward"), ("eager, forward mode", "forward")):
        losses = {c: EBNNLoss(actor, slope_coef=0.1, curvature_coef=c, input_gradient=gradient) for c in (0.0, 0.01)}
        optim = {c: torch.optim.Adam(loss.parameters(), 1e-3) for c, loss in losses.items()}

        def update(loss, optim):
            out = loss(batch.clone(False))
            optim.zero_grad()
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            optim.step()

        times = [timed(lambda lo=losses[c], op=optim[c]: update(lo, op), args.repeats * 4) for c in (0.0, 0.01)]
        row(f"neural Q update ({label})", *times, "batch 128, 64-64 tanh net, targets and step")


if __name__ == "__main__":
    main()
