"""The training recipe's learners: the paper's local quadratic Q and a neural Q, behind one
small interface (``greedy``, ``action_values``, ``value_and_slope``, ``replay``, state dicts)."""

from __future__ import annotations

import copy

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.modules import MLP, QValueActor
from torchrl.objectives import SoftUpdate

from ebnn_rl import keys
from ebnn_rl.instance_q import LocalQuadraticQ, LocalQuadraticReplay
from ebnn_rl.models import AngleEncoding
from ebnn_rl.objectives import EBNNLoss
from envs.navigation import ANGLE_DIMS, NUM_ACTIONS, OBS_DIM

LEARNERS = ("local_quadratic", "mlp")


def uses_curvature(cfg: DictConfig) -> bool:
    """Whether the learner fits curvature targets (``learner.curvature_coef > 0``): the explainer
    then writes the models' second derivatives and the weighting the curvature weights."""
    return float(cfg.learner.get("curvature_coef", 0.0)) > 0


def stored(rb: TensorDictReplayBuffer) -> TensorDictBase:
    """Every stored transition in the order it was collected. Replay and resume rely on that
    order (episodes whole, oldest first), which a storage that has wrapped around no longer
    keeps: that is refused, not silently reordered (the recipe's config check sizes the buffer
    for the whole run)."""
    data = rb[: len(rb)].exclude("index")  # the buffer's bookkeeping is not part of the episodes
    ids = data["collector", "traj_ids"]
    if len(ids) > 1 and (ids[1:] < ids[:-1]).any():
        raise RuntimeError(
            f"the replay buffer's storage has wrapped around (capacity {len(rb.storage)}): its transitions "
            "are no longer in the order they were collected; give replay.capacity room for every step of the run"
        )
    return data


class LocalQuadraticLearner:
    """The paper's learner: every stored transition is an instance; replay re-targets them all."""

    def __init__(self, cfg: DictConfig, action_spec):
        c = cfg.learner
        self.q = LocalQuadraticQ(
            OBS_DIM,
            NUM_ACTIONS,
            neighbours=c.neighbours,
            inductive_neighbours=c.inductive_neighbours,
            ridge=c.ridge,
            epsilon=c.epsilon,
            bounded=c.get("bounded", True),
            cache_size=c.get("cache_size", 8192),
            feature_scale=torch.tensor(list(c.feature_scale)),
            angle_dims=ANGLE_DIMS,
            curvature=uses_curvature(cfg),
        )
        self.trainer = LocalQuadraticReplay(
            self.q, gamma=cfg.gamma, lmbda=cfg.lmbda, curvature_coef=float(c.get("curvature_coef", 0.0))
        )
        self.greedy = self.q.greedy_policy()

    def action_values(self, observation: torch.Tensor) -> torch.Tensor:
        return self.q.action_values(observation)

    def value_and_slope(self, observation, action):
        value, grad = self.q.evaluate(observation)
        index = action.argmax(-1)
        rows = torch.arange(len(index))
        return value[rows, index], grad[rows, index]

    def replay(self, rb: TensorDictReplayBuffer, sweeps: int, targets: bool = True) -> TensorDictBase:
        """``sweeps`` times: every stored transition's targets under the current Q, then the
        memory re-targeted (:class:`~ebnn_rl.instance_q.LocalQuadraticReplay`). The returned
        transitions carry their targets whatever ``targets`` says (they come free)."""
        return self.trainer(stored(rb), sweeps)

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])


class MLPLearner:
    """A neural Q trained with EBNNLoss on ``[slices, T]`` batches from ``SliceSampler``."""

    def __init__(self, cfg: DictConfig, action_spec):
        c = cfg.learner
        encoding = AngleEncoding(OBS_DIM, ANGLE_DIMS)  # bearings as (cos θ, sin θ): no jump at ±π
        net = torch.nn.Sequential(
            encoding,
            MLP(
                in_features=encoding.out_features,
                out_features=NUM_ACTIONS,
                num_cells=[c.hidden, c.hidden],
                activation_class=torch.nn.Tanh,
            ),
        )
        actor = QValueActor(net, in_keys=[keys.OBSERVATION], spec=action_spec, action_space="one_hot")
        self.loss = EBNNLoss(
            actor, slope_coef=c.slope_coef, weighting=cfg.weighting, delay_value=True,
            curvature_coef=c.get("curvature_coef", 0.0),
        )  # fmt: skip
        self.loss.make_value_estimator(gamma=cfg.gamma, lmbda=cfg.lmbda)
        self.updater = SoftUpdate(self.loss, tau=c.tau)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=c.lr)
        self.updates = c.updates_per_sweep
        self.net = net
        # The policy (acting and evaluation) reads the online network, or the Polyak-averaged
        # target network: an average over the last ~1/tau updates, whose greedy actions do not
        # flip with each step's noise.
        if c.act_with not in ("online", "target"):
            raise ValueError(f"learner.act_with must be 'online' or 'target', got {c.act_with!r}")
        self.policy_net = net if c.act_with == "online" else self._target_copy(net)
        self.greedy = QValueActor(self.policy_net, in_keys=[keys.OBSERVATION], spec=action_spec, action_space="one_hot")

    def _target_copy(self, net: torch.nn.Module) -> torch.nn.Module:
        """``net``'s architecture holding the target parameters themselves (not copies of them):
        ``SoftUpdate`` and ``load_state_dict`` write those tensors in place, so the copy follows
        them with no parameter swap per call (the online parameters are ``net``'s own)."""
        target = copy.deepcopy(net)
        self.loss.target_value_network_params["module", "0", "module"].to_module(target)  # shares their storage
        return target.requires_grad_(False)

    def action_values(self, observation: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.policy_net(observation)

    def value_and_slope(self, observation, action):
        obs = observation.detach().requires_grad_(True)
        value = (self.net(obs) * action).sum(-1)
        (grad,) = torch.autograd.grad(value.sum(), obs)
        return value.detach(), grad

    def replay(self, rb: TensorDictReplayBuffer, sweeps: int, targets: bool = True) -> TensorDictBase:
        """``sweeps x updates_per_sweep`` gradient steps on sampled slices; returns every stored
        transition, with its targets under the target network if ``targets`` (a pass over the
        whole buffer: only recordings need it)."""
        for _ in range(sweeps * self.updates):
            out = self.loss(rb.sample())
            self.optim.zero_grad(set_to_none=True)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            self.optim.step()
            self.updater.step()
        data = stored(rb)
        if targets:
            self.loss.value_estimator(data, target_params=self.loss.target_value_network_params)
        return data

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
