"""The recovery controller's networks: agent tokens, the attention encoder, per-kind heads.

Every agent is a token: its observation goes through a per-kind linear layer (CAVs and lights have
different feature sizes) plus a learned kind embedding. ``ppo-attn`` runs the paper's Algorithm 1
over the tokens (dense -> memory -> Q/K/V attention with a key padding mask for empty CAV slots and
a learned memory token that is never masked -> residual + LayerNorm -> feed-forward -> residual +
LayerNorm); ``ppo`` (the baseline) is the same network with the attention block removed: the same
per-agent layers with shared weights and nothing shared across agents. Heads: CAV acceleration
(TanhNormal location and scale), light action (logits: follow / extend / end green, or keep /
switch), and a centralized value from the pooled tokens (the memory token for attention, the mean
over present tokens for the baseline) - or, for ``advantage = "per_agent"``, one value per agent
token (:class:`RecoveryAgentCritic`).
Nothing depends on the number of agents, so one network runs on every variant of a family.
:meth:`RecoveryActor.init_nominal` makes a fresh actor's deterministic actions exactly nominal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

KINDS = ("cav", "tl")
FEATURES = {"cav": 9, "tl": 11}  # mixedautonomy_env.observations.CAV_FEATURES / LIGHT_FEATURES
MIN_SCALE = 1e-3  # floor of the CAV head's (pre-tanh) scale


@dataclass(frozen=True)
class ModelConfig:
    """Network sizes."""

    dim: int = 64  # token width
    heads: int = 4  # attention heads
    ff_dim: int = 128  # feed-forward width
    hidden: int = 64  # head hidden width
    attention: bool = True  # False gives the ppo baseline
    light_actions: int = 3  # light head classes: 3 for control.light_action "programme", 2 for "switch"
    team: bool = False  # a learned team spread: exploration noise shared by all CAVs (TrainConfig.team_spread)


def presence(kind: str, obs: torch.Tensor) -> torch.Tensor:
    """Which tokens are real: CAV slots carry a ``present`` flag last; lights always exist."""
    if kind == "cav":
        return obs[..., -1] > 0.5
    return torch.ones(obs.shape[:-1], dtype=torch.bool, device=obs.device)


class MaskedSelfAttention(nn.Module):
    """Multi-head scaled dot-product attention over tokens, ignoring masked keys.

    Queries, keys and values are linear maps of the same tokens (Q = X W_Q, K = X W_K, V = X W_V);
    ``keep`` [B, S] marks the keys that may be attended to (at least one per row).
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"model dim {dim} must be a multiple of heads {heads}")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        b, s, d = x.shape
        q, k, v = self.qkv(x).view(b, s, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        context = nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=keep[:, None, None, :])
        return self.out(context.transpose(1, 2).reshape(b, s, d))


class Encoder(nn.Module):
    """Tokens of all agents -> contextual token features and one pooled feature.

    ``forward(cav_obs, tl_obs)`` takes [B, Nc, 9] and [B, Nt, 11] (either may have 0 agents) and
    returns (cav tokens [B, Nc, dim], light tokens [B, Nt, dim], pooled [B, dim]).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.embed = nn.ModuleDict({k: nn.Linear(FEATURES[k], d) for k in KINDS})
        self.kind = nn.ParameterDict({k: nn.Parameter(torch.zeros(d)) for k in KINDS})
        self.dense = nn.Sequential(nn.Tanh(), nn.Linear(d, d), nn.Tanh())
        if cfg.attention:
            self.memory = nn.Parameter(torch.randn(1, 1, d) * 0.1)  # the never-masked learned token
            self.attn = MaskedSelfAttention(d, cfg.heads)
            self.norm1 = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, cfg.ff_dim), nn.Tanh(), nn.Linear(cfg.ff_dim, d))
        self.norm2 = nn.LayerNorm(d)

    def forward(self, cav_obs: torch.Tensor, tl_obs: torch.Tensor):
        n_cav = cav_obs.shape[-2]
        tokens = torch.cat([self.embed["cav"](cav_obs) + self.kind["cav"],
                            self.embed["tl"](tl_obs) + self.kind["tl"]], dim=-2)
        present = torch.cat([presence("cav", cav_obs), presence("tl", tl_obs)], dim=-1)
        hidden = self.dense(tokens)
        if self.cfg.attention:
            # memory = [learned token; agent tokens]; queries are the same tokens, so the learned
            # token gathers the whole scene (the pooled feature) and no row is ever fully masked
            memory = torch.cat([self.memory.expand(hidden.shape[0], 1, -1), hidden], dim=1)
            keep = torch.cat([torch.ones_like(present[:, :1]), present], dim=1)
            context = self.norm1(self.attn(memory, keep) + memory)
        else:
            context = hidden
        out = self.norm2(self.ff(context) + context)
        if self.cfg.attention:
            pooled, out = out[:, 0], out[:, 1:]
        else:
            weight = present.unsqueeze(-1).to(out.dtype)
            pooled = (out * weight).sum(1) / weight.sum(1).clamp(min=1.0)
        return out[:, :n_cav], out[:, n_cav:], pooled


class RecoveryActor(nn.Module):
    """Encoder + one head per agent kind. Returns the distribution parameters of each kind."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.encoder = Encoder(cfg)
        h = cfg.hidden
        self.cav_head = nn.Sequential(nn.Linear(cfg.dim, h), nn.Tanh(), nn.Linear(h, 2))
        self.tl_head = nn.Sequential(nn.Linear(cfg.dim, h), nn.Tanh(), nn.Linear(h, cfg.light_actions))
        # pre-softplus team spread, one state-independent scalar (policy.TeamTanhNormal)
        self.team = nn.Parameter(torch.zeros(())) if cfg.team else None

    def team_scale(self) -> torch.Tensor | None:
        """The pre-tanh scale of the noise all CAVs share (a 0-d tensor), or None without a team spread."""
        return None if self.team is None else nn.functional.softplus(self.team) + MIN_SCALE

    @torch.no_grad()
    def init_nominal(self, scale: float, follow: float, team: float | None = None) -> None:
        """Start at nominal: the CAV location output exactly 0 in every state (its last-layer weights
        and bias zeroed, so tanh(loc) - the deterministic action - is a residual of exactly 0.0), the
        pre-tanh scale ``scale`` in every state (scale weights zeroed, bias softplus^-1), and light
        logits (b, 0, ..., 0) in every state with b = log(follow (K-1) / (1 - follow)), so
        p(action 0) = ``follow`` (0 is FOLLOW the programme; "keep" with ``light_actions`` 2). With a
        team spread its pre-tanh scale starts at ``team`` (the scale's if not given)."""
        cav, tl = self.cav_head[-1], self.tl_head[-1]
        cav.weight.zero_()
        cav.bias[0] = 0.0
        cav.bias[1] = math.log(math.expm1(max(scale - MIN_SCALE, 1e-6)))  # softplus^-1
        tl.weight.zero_()
        tl.bias.zero_()
        k = tl.out_features
        tl.bias[0] = math.log(follow * (k - 1) / (1.0 - follow))
        if self.team is not None:
            self.team.fill_(math.log(math.expm1(max((scale if team is None else team) - MIN_SCALE, 1e-6))))

    def forward(self, cav_obs: torch.Tensor, tl_obs: torch.Tensor):
        """(cav loc [B, Nc, 1], cav scale [B, Nc, 1], light logits [B, Nt, light_actions])."""
        cav, tl, _ = self.encoder(cav_obs, tl_obs)
        loc, raw_scale = self.cav_head(cav).chunk(2, dim=-1)
        scale = nn.functional.softplus(raw_scale) + MIN_SCALE
        return loc, scale, self.tl_head(tl)


class RecoveryCritic(nn.Module):
    """Encoder + a centralized value head on the pooled feature: the team's state value [B, 1]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.encoder = Encoder(cfg)
        self.head = nn.Sequential(nn.Linear(cfg.dim, cfg.hidden), nn.Tanh(), nn.Linear(cfg.hidden, 1))

    def forward(self, cav_obs: torch.Tensor, tl_obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(cav_obs, tl_obs)[2])



class RecoveryAgentCritic(nn.Module):
    """Encoder + one value head applied to every agent's output token: [B, Nc + Nt] values, CAV slots
    then lights (the order of the tokens and of ``agents.advantages.agent_log_probs``).

    The head reads each token with the pooled feature beside it ([token_i; pooled], 2 x dim), so
    every agent's value sees the whole scene with either encoder (the baseline's tokens do not see
    each other). Empty CAV slots give 0 (masked). Used by ``advantage = "per_agent"`` (training only).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.encoder = Encoder(cfg)
        self.head = nn.Sequential(nn.Linear(2 * cfg.dim, cfg.hidden), nn.Tanh(), nn.Linear(cfg.hidden, 1))

    def forward(self, cav_obs: torch.Tensor, tl_obs: torch.Tensor) -> torch.Tensor:
        cav, tl, pooled = self.encoder(cav_obs, tl_obs)
        tokens = torch.cat([cav, tl], dim=-2)
        value = self.head(torch.cat([tokens, pooled.unsqueeze(-2).expand_as(tokens)], dim=-1))[..., 0]
        present = torch.cat([presence("cav", cav_obs), presence("tl", tl_obs)], dim=-1)
        return value * present.to(value.dtype)
