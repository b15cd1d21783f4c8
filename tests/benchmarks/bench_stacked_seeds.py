"""Stacking seeds, weighed: a condition's seeds trained together in one process. The
neural EBNN update (TD(0) targets, E4-E6 with Tangent Prop, Adam; the network of the Fig. 4 runs)
for one seed through the library's modules (``EBNNLoss``), against the same arithmetic for
``--seeds`` seeds at once: one ``torch.func`` function ``vmap``-ed over their stacked parameters
and batches (and the same function for one seed), and the seeds as a batch dimension of plain
tensors (the MLP's layers as batched matrix products, ``∂Q/∂s`` by double backward).

    python tests/benchmarks/bench_stacked_seeds.py [--seeds 10] [--batch 128] [--threads 1] [--repeats 60]

Milliseconds per call and per seed, interleaved rounds, best round each; sampling excluded from
all (a stacked update would draw ``[seeds, batch]`` at once). Every loss is checked against
``EBNNLoss``'s on the same batch first, so all of them time the same numbers.
"""

from __future__ import annotations

import argparse
import copy

import torch
from _timing import timed
from bench_update import small_theory, stored_data
from tensordict import TensorDict
from torch.func import functional_call, grad, vmap
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.objectives import ValueEstimators

from ebnn_rl import AccuracyWeighting, EBNNLoss, ModelJacobianExplainer, WholeEpisodes
from ebnn_rl import functional as F
from envs import make_env
from recipes.dqn_ebnn import make_dqn_model

GAMMA, SLOPE_COEF = 0.8, 1.0


def explained_buffer(data, theory, batch: int) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(len(data)), sampler=RandomSampler(), batch_size=batch)
    explain = Compose(ModelJacobianExplainer(theory, max_prediction_error=4.0), AccuracyWeighting("lob"))
    rb.append_transform(WholeEpisodes(explain), invert=True)
    rb.extend(data.clone())
    return rb


def as_fields(sample: TensorDict) -> dict[str, torch.Tensor]:
    """The tensors the update reads, by name."""
    get = sample.get
    return dict(observation=get("observation"), action=get("action").float(), reward=get(("next", "reward")),
                terminated=get(("next", "terminated")).float(), next_observation=get(("next", "observation")),
                jacobian=get(("ebnn", "model_jacobian")), reward_gradient=get(("ebnn", "reward_gradient")),
                slope_weight=get(("ebnn", "slope_weight")).reshape(sample.shape))  # fmt: skip


def ebnn_loss(net, buffers, params, target_params, b: dict) -> torch.Tensor:
    """E6 with TD(0) targets (E4, E5 at λ = 0), ``EBNNLoss``'s arithmetic in one function of the parameters."""

    def best(s):  # max_a Q'(s, a) [B, 1]
        return functional_call(net, (target_params, buffers), (s,)).max(-1, keepdim=True).values

    next_value, g = F.input_gradient(best, b["next_observation"])
    live = 1 - b["terminated"]
    value_target = b["reward"] + GAMMA * live * next_value
    slope_target = b["reward_gradient"] + GAMMA * live * (g.unsqueeze(-2) @ b["jacobian"]).squeeze(-2)
    index = b["action"].argmax(-1, keepdim=True)

    def chosen(s):  # Q(s, a_t) [B, 1]
        return functional_call(net, (params, buffers), (s,)).gather(-1, index)

    q, slope = F.input_gradient(chosen, b["observation"])
    value_sq = (q - value_target.detach()).square().squeeze(-1)
    slope_sq = (slope - slope_target.detach()).square().sum(-1)
    return value_sq.mean() + SLOPE_COEF * (b["slope_weight"] * slope_sq).mean()


def library_update(rb, seed: int):
    """``EBNNLoss`` (TD(0), LOB*), Adam: a step on a given batch, and its loss."""
    torch.manual_seed(seed)
    model = make_dqn_model(make_env(seed=0).action_spec)
    loss = EBNNLoss(model, slope_coef=SLOPE_COEF, weighting="lob", delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)

    def step(sample):
        out = loss(sample)
        total = out["loss_value"] + out["loss_slope"]
        optim.zero_grad()
        total.backward()
        optim.step()

    return loss, step


def functional_update(net, seeds: int, like: EBNNLoss):
    """The same update as one ``torch.func`` call over ``seeds`` stacked parameter sets (each a
    copy of ``like``'s online and target parameters), with Adam over the stacked tensors."""
    buffers, online, target = split(net, like)
    params, target = stacked(online, seeds, trainable=True), stacked(target, seeds)
    optim = torch.optim.Adam(list(params.values()), lr=1e-3)
    grads = vmap(grad(lambda p, t, b: ebnn_loss(net, buffers, p, t, b)))

    def step(batch: dict):
        for p, g in zip(params.values(), grads(params, target, batch).values()):
            p.grad = g
        optim.step()

    return step


def batched_update(net, seeds: int, like: EBNNLoss):
    """The same update with the seeds as a batch dimension of plain tensors (the MLP's layers as
    batched matrix products over ``[seeds, ...]`` weights; ``∂Q/∂s`` by double backward, as
    ``EBNNLoss`` eager), with Adam over the stacked tensors: no ``torch.func`` transform."""
    _, online, target = split(net, like)
    encoding = net[0]  # AngleEncoding: elementwise over the leading dims
    layers = [name[: -len(".weight")] for name in online if name.endswith(".weight")]
    params, target = stacked(online, seeds, trainable=True), stacked(target, seeds)
    optim = torch.optim.Adam(list(params.values()), lr=1e-3)

    def q(p, s):  # [seeds, B, A]
        h = encoding(s)
        for i, name in enumerate(layers):
            h = torch.baddbmm(p[f"{name}.bias"].unsqueeze(-2), h, p[f"{name}.weight"].mT)
            h = torch.tanh(h) if i < len(layers) - 1 else h
        return h

    def loss(b):
        nxt = b["next_observation"].detach().requires_grad_(True)
        next_value = q(target, nxt).max(-1, keepdim=True).values
        (g,) = torch.autograd.grad(next_value.sum(), nxt)
        live = 1 - b["terminated"]
        value_target = b["reward"] + GAMMA * live * next_value.detach()
        slope_target = b["reward_gradient"] + GAMMA * live * (g.unsqueeze(-2) @ b["jacobian"]).squeeze(-2)
        obs = b["observation"].detach().requires_grad_(True)
        chosen = q(params, obs).gather(-1, b["action"].argmax(-1, keepdim=True))
        (slope,) = torch.autograd.grad(chosen.sum(), obs, create_graph=True)
        value_sq = (chosen - value_target).square().squeeze(-1)
        slope_sq = (slope - slope_target).square().sum(-1)
        return (value_sq.mean(-1) + SLOPE_COEF * (b["slope_weight"] * slope_sq).mean(-1)).sum()  # seeds' own means

    def step(batch: dict):
        total = loss(batch)
        optim.zero_grad()
        total.backward()
        optim.step()

    return loss, step


def stacked(tensors: dict, seeds: int, trainable: bool = False) -> dict:
    """Each tensor copied for every seed, ``[seeds, ...]``."""
    return {k: v.detach().expand(seeds, *v.shape).clone().requires_grad_(trainable) for k, v in tensors.items()}


def split(net, like: EBNNLoss) -> tuple[dict, dict, dict]:
    """``net``'s buffers, and ``like``'s online and target parameters by ``net``'s names (the
    loss keeps them under the ``QValueActor``'s ``module.0.module`` prefix)."""
    names = dict(net.named_parameters())
    inner = [like.value_network_params, like.target_value_network_params]
    online, target = ({".".join(k): v for k, v in p["module", "0", "module"].items(True, True)} for p in inner)
    buffers = {k: v for k, v in online.items() if k not in names}
    return buffers, {k: online[k] for k in names}, {k: target[k] for k in names}


def check_same_loss(net, like: EBNNLoss, sample: TensorDict) -> float:
    buffers, params, target = split(net, like)
    theirs = like(sample.clone())
    ours = ebnn_loss(net, buffers, params, target, as_fields(sample))
    gap = abs(float(ours) - float((theirs["loss_value"] + theirs["loss_slope"]).detach()))
    if not gap <= 1e-5 * max(1.0, abs(float(ours))):
        raise AssertionError(f"the function's loss {float(ours)} is not EBNNLoss's (gap {gap})")
    return gap


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--frames", type=int, default=2000, help="stored transitions")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rb = explained_buffer(stored_data(args.frames), small_theory(), args.batch)
    loss, library_step = library_update(rb, seed=0)
    net = copy.deepcopy(loss.value_network.module[0].module)  # the QValueActor's network; parameters passed in
    gap = check_same_loss(net, loss, rb.sample())
    one, stacked = functional_update(net, 1, loss), functional_update(net, args.seeds, loss)
    batched_loss, batched = batched_update(net, args.seeds, loss)
    one_batch = {k: v[None] for k, v in as_fields(rb.sample()).items()}
    batches = as_fields(rb.sample(args.seeds * args.batch).reshape(args.seeds, args.batch))
    first = {k: v[0] for k, v in batches.items()}
    check = {k: v.expand(args.seeds, *v.shape) for k, v in first.items()}  # one batch for every seed
    ours, theirs = float(batched_loss(check)) / args.seeds, float(ebnn_loss(net, *split(net, loss), first))
    if not abs(ours - theirs) <= 1e-5 * max(1.0, abs(theirs)):
        raise AssertionError(f"the batched loss {ours} is not the function's {theirs}")
    gap = max(gap, abs(ours - theirs))
    sample = rb.sample()
    cases = {
        "EBNNLoss + Adam (the library's modules), 1 seed": (lambda: library_step(sample), 1),
        "one torch.func function, 1 seed": (lambda: one(one_batch), 1),
        f"one torch.func function, {args.seeds} seeds stacked": (lambda: stacked(batches), args.seeds),
        f"batched matmuls, {args.seeds} seeds stacked": (lambda: batched(batches), args.seeds),
    }
    times = {}
    for _ in range(3):  # interleaved rounds: the machine's load falls on every case alike
        for name, (fn, _) in cases.items():
            times.setdefault(name, []).append(timed(fn, args.repeats // 3))
    base = min(times[next(iter(cases))])
    print(f"batch {args.batch} per seed, {args.threads} thread(s); every loss = EBNNLoss's to {gap:.1e}")
    print(f"{'update':52s} {'ms per call':>12s} {'ms per seed':>12s} {'per seed / library':>19s}")
    for name, (_, seeds) in cases.items():
        best = min(times[name])
        print(f"{name:52s} {best * 1e3:12.2f} {best * 1e3 / seeds:12.2f} {best / seeds / base:19.2f}")


if __name__ == "__main__":
    main()
