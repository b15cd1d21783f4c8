"""TD(λ) value and slope targets (E4, E5) over replay's stored episodes, laid out episode by
episode, against the loop over every stored step and TorchRL's vectorised return, in one run.

    python tests/benchmarks/bench_targets.py [--episodes 30,120,500] [--threads 1]

Replay hands the estimator every stored transition as one ``[T]`` sequence (episodes back to
back, 8-50 steps each). ``ebnn_rl.functional`` lays it out as ``[L, E]`` (``L`` the longest
episode) and runs TorchRL's ``td_lambda_return_estimate`` and the slope recursion over ``L``
steps; before, both looped over all ``T``. TorchRL's ``vec_td_lambda_return_estimate`` (values
only, a truncated geometric convolution) is the library's vectorised alternative; its values
agree to float rounding, ours are bitwise those of the step-by-step loop.

The neural learner's ``[slices, T]`` batches (16 x 8, as ``SliceSampler`` pads them: ``done``
repeated after an episode's end) are short: they loop over their own rows; the episode layout
forced on them and the every-step loop are printed beside it.
"""

from __future__ import annotations

import argparse

import torch
from _timing import timed
from torchrl.objectives.value.functional import td_lambda_return_estimate, vec_td_lambda_return_estimate

from ebnn_rl import functional as F

GAMMA, LMBDA, D = 0.8, 0.7, 4


def stored_episodes(n: int, gen: torch.Generator) -> dict:
    lengths = torch.randint(8, 51, (n,), generator=gen)
    T = int(lengths.sum())
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[lengths.cumsum(0) - 1] = True
    return {
        "V": torch.randn(T, 1, generator=gen),
        "R": torch.randn(T, 1, generator=gen),
        "g": torch.randn(T, D, generator=gen),
        "rho": torch.randn(T, D, generator=gen),
        "jac": torch.randn(T, D, D, generator=gen) * 0.5,
        "done": done,
        "terminated": done & (torch.rand(T, 1, generator=gen) < 0.5),
    }


def step_by_step_slope(g, rho, jac, done, terminated):
    """E5 looping over every stored step (the code before the episode layout)."""
    out, carry = torch.empty_like(rho), g[-1]
    for t in reversed(range(len(rho))):
        bootstrap = g[t] * (~terminated[t]).to(g.dtype)
        carry = torch.where(done[t], bootstrap, carry)
        row = GAMMA * ((1 - LMBDA) * bootstrap + LMBDA * carry)
        carry = out[t] = rho[t] + torch.einsum("...i,...ij->...j", row, jac[t])
    return out


def episode_layout(ep):
    args = (ep["done"], ep["terminated"])
    value = F.td_lambda_value_estimate(GAMMA, LMBDA, ep["V"], ep["R"], *args)
    return value, F.td_lambda_slope_estimate(GAMMA, LMBDA, ep["g"], ep["rho"], ep["jac"], *args)


def every_step(ep):
    args = (ep["done"], ep["terminated"])
    value = td_lambda_return_estimate(GAMMA, LMBDA, ep["V"], ep["R"], *args)
    return value, step_by_step_slope(ep["g"], ep["rho"], ep["jac"], *args)


def torchrl_vectorised(ep):
    return vec_td_lambda_return_estimate(GAMMA, LMBDA, ep["V"], ep["R"], ep["done"], ep["terminated"])


def sampled_batch(gen: torch.Generator, slices: int = 16, T: int = 8) -> dict:
    """A ``[slices, T]`` batch: about a third of the slices reach their episode's end and are padded."""
    ends = torch.where(torch.rand(slices, generator=gen) < 0.35, torch.randint(0, T, (slices,), generator=gen), T)
    done = (torch.arange(T) >= ends[:, None])[..., None]  # [slices, T, 1]
    return {
        "V": torch.randn(slices, T, 1, generator=gen),
        "R": torch.randn(slices, T, 1, generator=gen),
        "g": torch.randn(slices, T, D, generator=gen),
        "rho": torch.randn(slices, T, D, generator=gen),
        "jac": torch.randn(slices, T, D, D, generator=gen) * 0.5,
        "done": done,
        "terminated": done & (torch.rand(slices, T, 1, generator=gen) < 0.5),
    }


def every_step_batch(ep):
    """The every-step loop on ``[B, T]`` data: TorchRL's return for the values, E5 time first."""
    value = td_lambda_return_estimate(GAMMA, LMBDA, ep["V"], ep["R"], ep["done"], ep["terminated"])
    first = [ep[k].transpose(0, 1) for k in ("g", "rho", "jac", "done", "terminated")]
    return value, step_by_step_slope(*first).transpose(0, 1)


def episode_layout_forced(ep):
    short, F._SHORT_DATA = F._SHORT_DATA, 0
    try:
        return episode_layout(ep)
    finally:
        F._SHORT_DATA = short


def bench_batch(gen: torch.Generator, repeats: int) -> None:
    ep = sampled_batch(gen)
    results = [episode_layout(ep), episode_layout_forced(ep), every_step_batch(ep)]
    same = all(torch.equal(a, b) for other in results[1:] for a, b in zip(results[0], other))
    rows, forced, loop = (
        timed(lambda f=f: f(ep), repeats) for f in (episode_layout, episode_layout_forced, every_step_batch)
    )
    print(f"\nA [16, 8] sampled batch (the neural learner's), ms: own rows {1e3 * rows:.3f}, "
          f"episode layout forced {1e3 * forced:.3f} ({forced / rows:.2f}x), every step {1e3 * loop:.3f} "
          f"({loop / rows:.2f}x)" + ("" if same else "   (NOT bitwise equal!)"))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", default="30,120,500")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    print("TD(lambda) value + slope targets of every stored transition, ms per replay sweep")
    head = ("transitions", "episode layout", "every step", "speed-up", "TorchRL vec (values)")
    print(f"{'stored episodes':>16s}" + "".join(f"{h:>22s}" for h in head))
    for n in (int(x) for x in args.episodes.split(",")):
        ep = stored_episodes(n, gen)
        ours = timed(lambda ep=ep: episode_layout(ep), args.repeats)
        loop = timed(lambda ep=ep: every_step(ep), 1 if n > 200 else args.repeats)
        vec = timed(lambda ep=ep: torchrl_vectorised(ep), args.repeats)
        same = all(torch.equal(a, b) for a, b in zip(episode_layout(ep), every_step(ep)))
        cells = (
            f"{len(ep['V']):,d}",
            f"{1e3 * ours:.2f}",
            f"{1e3 * loop:.2f}",
            f"{loop / ours:.1f}x",
            f"{1e3 * vec:.2f}",
        )
        print(f"{n:16,d}" + "".join(f"{c:>22s}" for c in cells) + ("" if same else "   (NOT bitwise equal!)"))
    bench_batch(gen, max(args.repeats, 200))


if __name__ == "__main__":
    main()
