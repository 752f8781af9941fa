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

from agents.models import FEATURES, KINDS, ModelConfig, RecoveryActor, RecoveryAgentCritic, RecoveryCritic, presence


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


class TeamTanhNormal(SlotTanhNormal):
    """:class:`SlotTanhNormal` plus one exploration noise that all present CAVs of a step share.

    Pre-tanh, slot i's value is u_i = loc_i + scale_i e_i + team z, with e_i and z independent
    standard normals: a joint Gaussian with covariance diag(scale^2) + team^2 11^T over the present
    slots, so exploring a push of the whole team does not take n independent draws. ``team`` is the
    pre-tanh team scale, broadcastable to ``loc`` ([B, Nc, 1], equal over slots). The joint
    log-probability (Sherman-Morrison) is the independent one plus
    c = team^2 S1^2 / (2 (1 + team^2 S0)) - log(1 + team^2 S0) / 2, with S0 = sum 1 / scale_i^2 and
    S1 = sum r_i / scale_i^2 over present slots (r = u - loc); c is spread evenly over the present
    slots, so the per-slot values sum to the joint one but are not per-agent probabilities (the
    ``agent`` ratio is refused with a team spread). The median (deterministic action) is unchanged.
    """

    def __init__(self, loc, scale, present, team, low=-1.0, high=1.0):
        super().__init__(loc, scale, present, low=low, high=high)
        self.team = team.expand_as(loc)[..., :1, :]  # [B, 1, 1]

    def _correction(self, preimage: torch.Tensor) -> torch.Tensor:
        """c / n on every present slot ([..., B, Nc]) for pre-tanh values ``preimage`` [..., B, Nc, 1]."""
        weight = self.present.unsqueeze(-1) / self.scale.pow(2)
        s0 = weight.sum(-2, keepdim=True)
        s1 = (weight * (preimage - self.loc)).sum(-2, keepdim=True)
        t2 = self.team.pow(2)
        c = 0.5 * t2 * s1.pow(2) / (1.0 + t2 * s0) - 0.5 * torch.log1p(t2 * s0)
        n = self.present.sum(-1, keepdim=True).clamp(min=1.0)
        return c[..., 0] / n * self.present

    def _score(self, preimage: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        jac = self.transforms[0].log_abs_det_jacobian(preimage, value).sum(-1)
        return (self.base_dist.log_prob(preimage) - jac) * self.present + self._correction(preimage)

    def _preimage(self, sample_shape, reparameterise: bool) -> torch.Tensor:
        shape = torch.Size(sample_shape)
        base = self.base_dist.rsample(shape) if reparameterise else self.base_dist.sample(shape)
        z = torch.randn(shape + self.team.shape, dtype=base.dtype, device=base.device)
        out = base + self.team * z
        return out if reparameterise else out.detach()

    def log_prob(self, value):
        return super().log_prob(value) + self._correction(self.transforms[0].inv(value))

    def rsample(self, sample_shape=()):
        return self.transforms[0](self._preimage(sample_shape, True))

    def sample(self, sample_shape=()):
        with torch.no_grad():
            return self.transforms[0](self._preimage(sample_shape, False))

    def sample_and_log_prob(self, sample_shape=()):
        preimage = self._preimage(sample_shape, False)
        with torch.no_grad():
            value = self.transforms[0](preimage)
        return value, self._score(preimage, value)

    def rsample_and_log_prob(self, sample_shape=()):
        preimage = self._preimage(sample_shape, True)
        value = self.transforms[0](preimage)
        return value, self._score(preimage, value)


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
        team = self.net.team_scale()
        out = []
        for kind in self.groups:
            if kind == "cav":
                out += [loc.reshape(*lead, *loc.shape[1:]), scale.reshape(*lead, *scale.shape[1:]),
                        presence("cav", cav).reshape(*lead, cav.shape[1])]
                if team is not None:
                    out.append(team.expand(*lead, *scale.shape[1:]))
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


class AgentCriticValue(CriticValue):
    """:class:`CriticValue` of a :class:`~agents.models.RecoveryAgentCritic`: one value per agent
    ([..., Nc + Nt], return units; an empty slot's is the running mean), the same running statistics."""

    def forward(self, *obs: torch.Tensor):
        cav, tl, lead = self.inputs(*obs)
        value = self.net(cav, tl)
        return value.reshape(*lead, value.shape[-1]) * self.std + self.mean


def actor_network(actor) -> RecoveryActor:
    """The :class:`RecoveryActor` network inside an actor from :func:`build_modules` (TorchRL's
    ProbabilisticActor -> TensorDictModule(ActorParams) -> net; checkpoints store its weights under
    the same path, ``module.0.module.net.``)."""
    return actor.module[0].module.net


def build_modules(cfg: ModelConfig, groups: tuple[str, ...], action_bounds: tuple[float, float],
                  init_spread: float | None = None, init_follow: float = 0.8, team_spread: float | None = None,
                  agent_values: bool = False):
    """(actor, critic) TorchRL modules for the groups of one env (``("cav",)``, ``("tl",)`` or both).

    The critic writes ``state_value`` [..., 1], or with ``agent_values`` (``advantage = "per_agent"``)
    ``agent_value`` [..., Nc + Nt], one per agent (:class:`AgentCriticValue`).

    With ``init_spread`` (m/s^2) the actor starts at nominal (:meth:`RecoveryActor.init_nominal`):
    CAV location 0 with a spread of about ``init_spread`` (the pre-tanh scale times the half range),
    p(light action 0) = ``init_follow``; with ``cfg.team`` the shared CAV noise
    (:class:`TeamTanhNormal`) starts at a spread of about ``team_spread`` (m/s^2; ``init_spread``'s
    if not given)."""
    groups = tuple(k for k in KINDS if k in groups)
    in_keys = [(g, "observation") for g in groups]
    out_keys, dist_map, names, extra = [], {}, {}, {}
    for g in groups:
        if g == "cav":
            out_keys += [("params", "cav", "loc"), ("params", "cav", "scale"), ("params", "cav", "present")]
            out_keys += [("params", "cav", "team")] if cfg.team else []
            dist_map["cav"] = TeamTanhNormal if cfg.team else SlotTanhNormal
            extra["cav"] = {"low": action_bounds[0], "high": action_bounds[1]}
        else:
            out_keys += [("params", "tl", "logits"), ("params", "tl", "present")]
            dist_map["tl"] = SlotCategorical
        names[g] = (g, "action")
    actor_net = RecoveryActor(cfg)
    if init_spread is not None:
        half = 0.5 * (action_bounds[1] - action_bounds[0])
        actor_net.init_nominal(init_spread / half, init_follow, None if team_spread is None else team_spread / half)
    params = TensorDictModule(ActorParams(actor_net, groups), in_keys=in_keys, out_keys=out_keys)
    actor = ProbabilisticActor(
        params, in_keys=["params"], out_keys=[(g, "action") for g in groups],
        distribution_class=CompositeDistribution,
        distribution_kwargs={"distribution_map": dist_map, "name_map": names, "extra_kwargs": extra},
        return_log_prob=True, log_prob_key="sample_log_prob",
    )
    if agent_values:
        critic = TensorDictModule(AgentCriticValue(RecoveryAgentCritic(cfg), groups), in_keys=in_keys,
                                  out_keys=["agent_value"])
    else:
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


MIN_AGENTS = 2  # an exported program's smallest agent count per kind (pad with zero rows; its meta.json)


def observations_to_tensors(obs: dict[str, np.ndarray], n_cav: int, n_tl: int) -> tuple[torch.Tensor, torch.Tensor]:
    """PettingZoo observation dict -> ([1, Nc, 9], [1, Nt, 11]) float32 tensors (at least MIN_AGENTS rows)."""
    cav = np.zeros((1, max(n_cav, MIN_AGENTS), FEATURES["cav"]), np.float32)
    tl = np.zeros((1, max(n_tl, MIN_AGENTS), FEATURES["tl"]), np.float32)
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
