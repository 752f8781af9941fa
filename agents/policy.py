"""TorchRL modules around the networks, the exportable policy, and the PettingZoo-side policy.

In TorchRL the controller is one centralized policy over all agents: its log-probability is the sum
over present agents (CAV slots that hold a vehicle, all lights) of each agent's log-probability, so
PPO's ratio and entropy cover the joint action and empty slots contribute nothing. Groups follow
TorchRL's ``PettingZooWrapper``: ``cav`` (actions [.., Nc, 1], residual m/s^2) and ``tl`` (actions
[.., Nt]: 0 follow / 1 extend / 2 end green, or 0 keep / 1 switch with ``light_action = "switch"``).

Deterministic actions (evaluation, export): a CAV's is tanh of its location mapped onto the bounds -
the TanhNormal's median - and a light's is the argmax of its logits. A fresh actor
(:func:`build_modules` with ``init_spread``) has location exactly 0 and argmax 0, so with the
symmetric bounds every family has (low = -high) its deterministic actions are exactly 0.0 m/s^2 and
FOLLOW: the nominal behaviour, bit for bit.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict.nn import CompositeDistribution, TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, TanhNormal

from agents.models import FEATURES, KINDS, ModelConfig, RecoveryActor, RecoveryCritic, presence


class SlotTanhNormal(TanhNormal):
    """TanhNormal acceleration per CAV slot; empty slots add nothing to log-probability or entropy."""

    def __init__(self, loc, scale, present, low=-1.0, high=1.0):
        super().__init__(loc, scale, low=low, high=high)
        self.present = present.to(loc.dtype)

    def log_prob(self, value):
        return super().log_prob(value) * self.present

    def sample_and_log_prob(self, sample_shape=()):
        value, log_prob = super().sample_and_log_prob(sample_shape)
        return value, log_prob * self.present

    def rsample_and_log_prob(self, sample_shape=()):
        value, log_prob = super().rsample_and_log_prob(sample_shape)
        return value, log_prob * self.present


class SlotCategorical(Categorical):
    """A light's action (follow / extend / end green, or keep / switch), masked like :class:`SlotTanhNormal`."""

    def __init__(self, logits, present):
        super().__init__(logits=logits)
        self.present = present.to(logits.dtype)

    def log_prob(self, value):
        return super().log_prob(value) * self.present

    def entropy(self):
        return super().entropy() * self.present

    @property
    def deterministic_sample(self):
        return self.logits.argmax(-1)


def _with_batch(x: torch.Tensor) -> tuple[torch.Tensor, torch.Size]:
    lead = x.shape[:-2]
    return x.reshape(-1, *x.shape[-2:]), lead


class _GroupNet(nn.Module):
    """Runs an actor or critic network on the groups present, with any leading batch shape."""

    def __init__(self, net: nn.Module, groups: tuple[str, ...]) -> None:
        super().__init__()
        self.net, self.groups = net, groups

    def inputs(self, *obs: torch.Tensor):
        named = dict(zip(self.groups, obs))
        ref = obs[0]
        flat = {}
        lead = None
        for kind in KINDS:
            if kind in named:
                flat[kind], lead = _with_batch(named[kind])
            else:
                flat[kind] = ref.new_zeros((ref[..., 0, 0].numel(), 0, FEATURES[kind]))
        return flat["cav"], flat["tl"], lead


class ActorParams(_GroupNet):
    """Observations of each group -> distribution parameters of each group."""

    def forward(self, *obs: torch.Tensor):
        cav, tl, lead = self.inputs(*obs)
        loc, scale, logits = self.net(cav, tl)
        out = []
        for kind in self.groups:
            if kind == "cav":
                out += [loc.reshape(*lead, *loc.shape[1:]), scale.reshape(*lead, *scale.shape[1:]),
                        presence("cav", cav).reshape(*lead, cav.shape[1])]
            else:
                out += [logits.reshape(*lead, *logits.shape[1:]), presence("tl", tl).reshape(*lead, tl.shape[1])]
        return tuple(out)


class CriticValue(_GroupNet):
    """The critic in return units: the network predicts normalised values, ``value * std + mean``.

    ``mean``/``std`` are running statistics of the value targets (:meth:`update_stats`; from the
    second batch on PopArt's "preserve outputs": the last layer is rescaled so the returned values do
    not jump). Only training uses the critic; evaluation and export read the actor alone.
    """

    def __init__(self, net: nn.Module, groups: tuple[str, ...]) -> None:
        super().__init__(net, groups)
        self.register_buffer("mean", torch.zeros(()))
        self.register_buffer("std", torch.ones(()))
        self.register_buffer("seen", torch.zeros((), dtype=torch.bool))

    def forward(self, *obs: torch.Tensor):
        cav, tl, lead = self.inputs(*obs)
        return self.net(cav, tl).reshape(*lead, 1) * self.std + self.mean

    def normalize(self, value: torch.Tensor) -> torch.Tensor:
        return (value - self.mean) / self.std

    @torch.no_grad()
    def update_stats(self, targets: torch.Tensor, decay: float) -> None:
        """Blend the targets' mean and std into the running ones (the first batch sets them)."""
        targets = targets.detach().float()
        mean, sq = targets.mean(), targets.pow(2).mean()
        if bool(self.seen):
            mean = (1 - decay) * self.mean + decay * mean
            sq = (1 - decay) * (self.std.pow(2) + self.mean.pow(2)) + decay * sq
        std = (sq - mean.pow(2)).clamp(min=1e-4).sqrt()
        if bool(self.seen):  # the first batch sets the scale: an untrained critic's outputs mean nothing
            last = self.net.head[-1]
            last.weight.mul_(self.std / std)
            last.bias.mul_(self.std).add_(self.mean - mean).div_(std)
        self.mean.copy_(mean)
        self.std.copy_(std)
        self.seen.fill_(True)


def build_modules(cfg: ModelConfig, groups: tuple[str, ...], action_bounds: tuple[float, float],
                  init_spread: float | None = None, init_follow: float = 0.8):
    """(actor, critic) TorchRL modules for the groups of one env (``("cav",)``, ``("tl",)`` or both).

    With ``init_spread`` (m/s^2) the actor starts at nominal (:meth:`RecoveryActor.init_nominal`):
    CAV location 0 with a spread of about ``init_spread`` (the pre-tanh scale times the half range),
    p(light action 0) = ``init_follow``."""
    groups = tuple(k for k in KINDS if k in groups)
    in_keys = [(g, "observation") for g in groups]
    out_keys, dist_map, names, extra = [], {}, {}, {}
    for g in groups:
        if g == "cav":
            out_keys += [("params", "cav", "loc"), ("params", "cav", "scale"), ("params", "cav", "present")]
            dist_map["cav"] = SlotTanhNormal
            extra["cav"] = {"low": action_bounds[0], "high": action_bounds[1]}
        else:
            out_keys += [("params", "tl", "logits"), ("params", "tl", "present")]
            dist_map["tl"] = SlotCategorical
        names[g] = (g, "action")
    actor_net = RecoveryActor(cfg)
    if init_spread is not None:
        actor_net.init_nominal(init_spread / (0.5 * (action_bounds[1] - action_bounds[0])), init_follow)
    params = TensorDictModule(ActorParams(actor_net, groups), in_keys=in_keys, out_keys=out_keys)
    actor = ProbabilisticActor(
        params, in_keys=["params"], out_keys=[(g, "action") for g in groups],
        distribution_class=CompositeDistribution,
        distribution_kwargs={"distribution_map": dist_map, "name_map": names, "extra_kwargs": extra},
        return_log_prob=True, log_prob_key="sample_log_prob",
    )
    critic = TensorDictModule(CriticValue(RecoveryCritic(cfg), groups), in_keys=in_keys, out_keys=["state_value"])
    return actor, critic


class ExportablePolicy(nn.Module):
    """Deterministic actions from padded observations, for ``torch.export``.

    ``forward(cav_obs [B, Nc, 9], tl_obs [B, Nt, 11]) -> (accel [B, Nc] m/s^2, switch [B, Nt] int64)``.
    Pad a missing group with zero rows (present = 0); padded CAV slots get acceleration 0.
    CAVs: tanh(loc) onto [low, high] (the TanhNormal's median); with low = -high, loc 0 gives exactly
    0.0 (-h + (0 + 1) * 0.5 * 2h = 0 in floating point), the env's "no command". Lights: argmax.
    """

    def __init__(self, actor_net: RecoveryActor, low: float, high: float) -> None:
        super().__init__()
        self.net, self.low, self.high = actor_net, float(low), float(high)

    def forward(self, cav_obs: torch.Tensor, tl_obs: torch.Tensor):
        loc, _, logits = self.net(cav_obs, tl_obs)
        accel = self.low + (torch.tanh(loc[..., 0]) + 1.0) * 0.5 * (self.high - self.low)
        accel = accel * presence("cav", cav_obs).to(accel.dtype)
        return accel, logits.argmax(-1)


def observations_to_tensors(obs: dict[str, np.ndarray], n_cav: int, n_tl: int) -> tuple[torch.Tensor, torch.Tensor]:
    """PettingZoo observation dict -> ([1, Nc, 9], [1, Nt, 11]) float32 tensors (at least 2 rows)."""
    cav = np.zeros((1, max(n_cav, 2), FEATURES["cav"]), np.float32)
    tl = np.zeros((1, max(n_tl, 2), FEATURES["tl"]), np.float32)
    for i in range(n_cav):
        cav[0, i] = obs[f"cav_{i}"]
    for i in range(n_tl):
        tl[0, i] = obs[f"tl_{i}"]
    return torch.from_numpy(cav), torch.from_numpy(tl)


def actions_from_tensors(accel: torch.Tensor, switch: torch.Tensor, n_cav: int, n_tl: int) -> dict:
    """Deterministic policy outputs -> the PettingZoo action dict."""
    out = {f"cav_{i}": np.array([float(accel[0, i])], np.float32) for i in range(n_cav)}
    out.update({f"tl_{i}": int(switch[0, i]) for i in range(n_tl)})
    return out
