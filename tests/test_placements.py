"""The places a TorchRL user puts EBNN's modules, each tested as a whole pipeline
(placement -> weighting -> estimator -> loss) against explaining each collected episode alone."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import Compose, SerialEnv

from ebnn_rl import keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.models import ActionModels
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer, WholeEpisodes
from envs.torchrl_env import make_env
from envs.transitions import collect_transitions


@pytest.fixture(scope="module")
def theory():
    return ActionModels(4, 5, 12, angle_dims=(1, 3)).fit(collect_transitions(300, seed=0), steps=400)


@pytest.fixture(scope="module")
def q_net():
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))


def explain(theory):
    return Compose(ModelJacobianExplainer(theory, max_prediction_error=0.5), AccuracyWeighting("lob"))


def targets(td, q_net):
    return TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net)(td)


def reference(theory, q_net, episodes):
    """Each episode explained, weighted and targeted alone."""
    return [targets(explain(theory)(ep.clone()), q_net) for ep in episodes]


def split_episodes(flat):
    ends = flat["next", "done"].squeeze(-1).nonzero().squeeze(-1).tolist()
    starts = [0, *(e + 1 for e in ends[:-1])]
    return [flat[s : e + 1] for s, e in zip(starts, ends)]


def assert_same(got, want):
    for key in (keys.ACCURACY, keys.SLOPE_WEIGHT, keys.VALUE_TARGET, keys.SLOPE_TARGET, keys.MODEL_JACOBIAN):
        torch.testing.assert_close(got[key], want[key], msg=f"{key}")


def test_padded_collector_batches_equal_each_episode_alone(theory, q_net):
    collector = Collector(lambda: make_env(seed=3), None, frames_per_batch=60, trajs_per_batch=4, total_frames=-1)
    batch = next(iter(collector))  # [4, T] padded, with ("collector", "mask")
    collector.shutdown()
    mask = batch[keys.COLLECTOR_MASK]
    assert batch.ndim == 2 and not mask.all(), "the batch should hold padding"
    out = targets(explain(theory)(batch.clone()), q_net)  # main: "action ... is not one-hot"
    for row, want in zip(out, reference(theory, q_net, [batch[i][mask[i]] for i in range(len(batch))])):
        assert_same(row[: len(want)], want)
        assert (row[keys.SLOPE_WEIGHT][len(want) :] == 0).all()  # padded steps are never trusted
    loss = EBNNLoss(q_net, delay_value=False)
    padded = loss(out)
    valid = torch.cat([out[i][mask[i]] for i in range(len(out))])
    alone = EBNNLoss(q_net, delay_value=False)(valid.exclude(keys.COLLECTOR_MASK))
    torch.testing.assert_close(padded["loss_value"], alone["loss_value"])
    torch.testing.assert_close(padded["loss_slope"], alone["loss_slope"])


def test_replay_buffer_write_equals_each_episode_alone(theory, q_net):
    collector = Collector(
        lambda: make_env(seed=4), None, frames_per_batch=60, trajs_per_batch=4, traj_format="cat", total_frames=-1
    )
    flat = next(iter(collector))
    collector.shutdown()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    rb.append_transform(explain(theory), invert=True)
    rb.extend(flat.clone())
    stored = targets(rb[: len(rb)], q_net)
    for got, want in zip(split_episodes(stored), reference(theory, q_net, split_episodes(flat))):
        assert_same(got, want)


def test_weighting_as_a_sampling_transform_is_refused_not_sliced(theory):
    collector = Collector(
        lambda: make_env(seed=5), None, frames_per_batch=80, trajs_per_batch=4, traj_format="cat", total_frames=-1
    )
    flat = next(iter(collector))
    collector.shutdown()
    sampler = SliceSampler(slice_len=3, traj_key=("collector", "traj_ids"), strict_length=False)
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(1000), sampler=sampler, batch_size=12, transform=explain(theory)
    )
    rb.extend(flat)
    with pytest.raises(RuntimeError, match="a replay-buffer sample"):  # main: C_t multiplied to the end of the slice
        rb.sample()
    # the explainer alone needs nothing but each transition: at sample time it gives the numbers
    # of the whole stored data explained at once
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(1000),
        sampler=sampler,
        batch_size=12,
        transform=ModelJacobianExplainer(theory, max_prediction_error=0.5),
    )
    rb.extend(flat)
    sample = rb.sample()
    whole = ModelJacobianExplainer(theory, max_prediction_error=0.5)(flat.clone())[sample["index"].reshape(-1)]
    for key in (keys.MODEL_JACOBIAN, keys.REWARD_GRADIENT, keys.ACCURACY):
        torch.testing.assert_close(sample[key], whole[key])


def test_a_batch_cut_mid_episode_is_refused():
    weighting = AccuracyWeighting("lob")
    data = TensorDict(
        {keys.ACCURACY: torch.full((6, 1), 0.5), "next": {"done": torch.zeros(6, 1, dtype=torch.bool)}}, [6]
    )
    with pytest.raises(RuntimeError, match="runs off the end"):
        weighting(data)
    data["next", "done"][-1] = True
    assert weighting(data)[keys.SLOPE_WEIGHT][0].item() == pytest.approx(0.5**6)
    data[keys.TRAJ_IDS] = torch.tensor([0, 0, 0, 1, 1, 1])  # a new trajectory begins where none ended
    with pytest.raises(RuntimeError, match="ends without done"):
        weighting(data)


# ------------------------------------------------- the placements of TorchRL's own DQN recipe


def collect(num_envs=2, frames_per_batch=30, batches=4, seed=6):
    """TorchRL's frames-per-batch loop: each batch flattened with ``reshape(-1)``, as the DQN recipe does.
    The random policy draws from torch's global generator: seeded here, so the data do not depend
    on which tests ran before in the same worker (env 0's cut last step once did)."""
    torch.manual_seed(seed)
    make = (
        (lambda: make_env(seed=seed)) if num_envs == 1 else (lambda: SerialEnv(num_envs, lambda: make_env(seed=seed)))
    )
    collector = Collector(make, None, frames_per_batch=frames_per_batch, total_frames=frames_per_batch * batches)
    out = [batch for batch in collector]
    collector.shutdown()
    return out


def ended_episodes(flat):
    """Each trajectory of ``flat`` that ended, alone, in time order."""
    ids = flat[keys.TRAJ_IDS]
    ended = ids[flat["next", "done"].squeeze(-1)].unique().tolist()
    return [flat[ids == i] for i in ended]


def test_frames_per_batch_loop_stores_whole_episodes_equal_each_episode_alone(theory, q_net):
    batches = collect()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    hold = WholeEpisodes(explain(theory))
    rb.append_transform(hold, invert=True)
    for batch in batches:
        rb.extend(batch.reshape(-1))  # main: LOB* refused "an episode runs off the end" on every batch
    flat = torch.cat([b.reshape(-1) for b in batches])
    want = reference(theory, q_net, ended_episodes(flat))
    got = {ep[keys.TRAJ_IDS][0].item(): ep for ep in split_episodes(targets(rb[: len(rb)].exclude("index"), q_net))}
    assert len(got) == len(want) > 2  # stored as they end: an episode cut by a batch after later ones
    for w in want:
        assert_same(got[w[keys.TRAJ_IDS][0].item()], w)
    assert len(rb) + hold.pending == flat.numel()  # every step stored or held, none lost
    # ... through to the loss: the stored episodes' loss is that of the episodes alone
    stored_loss = EBNNLoss(q_net, delay_value=False)(rb[: len(rb)].exclude("index"))
    alone = EBNNLoss(q_net, delay_value=False)(torch.cat([explain(theory)(ep.clone()) for ep in ended_episodes(flat)]))
    for key in ("loss_value", "loss_slope"):
        torch.testing.assert_close(stored_loss[key], alone[key])


def test_a_random_sample_gets_each_transitions_own_targets(theory, q_net):
    from torchrl.objectives import ValueEstimators

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=64)  # TorchRL's RandomSampler
    rb.append_transform(WholeEpisodes(explain(theory)), invert=True)
    for batch in collect(num_envs=1, frames_per_batch=100):
        rb.extend(batch.reshape(-1))
    sample = rb.sample()
    storage = rb[: len(rb)].exclude("index")
    successor = storage[1:][~storage["next", "done"][:-1].squeeze(-1)]  # a transition's own next one
    first = storage[:-1][~storage["next", "done"][:-1].squeeze(-1)][:1]
    sample = torch.cat([first, successor[:1], sample.exclude("index")])  # rows 0 -> 1: a true piece of trajectory
    perm = torch.randperm(len(sample), generator=torch.Generator().manual_seed(0))
    # TD(0), a random sampler's estimator: the loss does not depend on the sample's order
    loss = EBNNLoss(q_net, delay_value=False).make_value_estimator(ValueEstimators.TD0)
    out, shuffled = loss(sample.clone()), loss(sample[perm].clone())
    torch.testing.assert_close(shuffled["loss_value"], out["loss_value"])
    torch.testing.assert_close(shuffled["loss_slope"], out["loss_slope"])
    # TD(λ): each transition's own one-step targets wherever the next row is not its successor
    # (main: chained across the whole sample, so shuffling moved the same targets by up to 1.1)
    got = targets(sample.clone(), q_net)
    for i in range(1, len(sample), 5):
        alone = targets(sample[i : i + 1].clone(), q_net)
        torch.testing.assert_close(got[i : i + 1][keys.VALUE_TARGET], alone[keys.VALUE_TARGET])
        torch.testing.assert_close(got[i : i + 1][keys.SLOPE_TARGET], alone[keys.SLOPE_TARGET])
    # ... and the λ-return of that true piece where a transition is followed by its successor
    piece = targets(sample[:2].clone(), q_net)
    torch.testing.assert_close(got[:1][keys.VALUE_TARGET], piece[:1][keys.VALUE_TARGET])
    torch.testing.assert_close(got[:1][keys.SLOPE_TARGET], piece[:1][keys.SLOPE_TARGET])
    assert not torch.allclose(piece[:1][keys.VALUE_TARGET], targets(sample[:1].clone(), q_net)[keys.VALUE_TARGET])


def test_a_batch_flattened_across_envs_is_cut_at_each_seam(theory, q_net):
    batch = collect(num_envs=2, frames_per_batch=40, batches=1)[0]  # [2 envs, 20 steps]
    assert not batch["next", "done"][0, -1].item(), "env 0's last step should be cut by frames_per_batch"
    explainer = Compose(ModelJacobianExplainer(theory, max_prediction_error=0.5), AccuracyWeighting("uniform"))
    per_env = targets(explainer(batch.clone()), q_net)  # each row alone: its last step is a cut
    flat = targets(explainer(batch.reshape(-1).clone()), q_net)
    # main: env 0's cut last step chained to env 1's first (|ΔQ̂| up to 0.56 before the seam)
    assert_same(flat, per_env.reshape(-1))
    loss = EBNNLoss(q_net, weighting="uniform", delay_value=False)
    torch.testing.assert_close(loss(explainer(batch.reshape(-1).clone()))["loss_slope"], loss(per_env)["loss_slope"])


def test_priority_weights_of_a_sample_weight_the_loss(theory, q_net):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=32)
    rb.append_transform(WholeEpisodes(explain(theory)), invert=True)
    for batch in collect(num_envs=1, frames_per_batch=100, batches=2):
        rb.extend(batch.reshape(-1))
    sample = rb.sample()
    # injected importance weights, as TorchRL's prioritized samplers write them (their compiled
    # extension does not load against this project's torch: README)
    sample["priority_weight"] = torch.rand(len(sample), generator=torch.Generator().manual_seed(1))
    per_step = EBNNLoss(q_net, delay_value=False, reduction="none")(sample.exclude("priority_weight"))
    out = EBNNLoss(q_net, delay_value=False)(sample)
    w = sample["priority_weight"]
    torch.testing.assert_close(out["loss_value"], (w * per_step["loss_value"]).sum() / w.sum())
    torch.testing.assert_close(out["loss_slope"], (w * per_step["loss_slope"]).sum() / w.sum())
    # the priority written back is each step's whole loss, value and slope terms
    torch.testing.assert_close(sample["td_error"].squeeze(-1), per_step["loss_value"] + per_step["loss_slope"])
