"""Per-agent advantages and losses (``TrainConfig.advantage = "per_agent"``, MAPPO-style).

With ``advantage = "joint"`` (the default) GAE runs on the team reward with one centralized value
(TorchRL's ``GAE`` in :mod:`agents.train`) and every agent's action gets the step's team advantage.
With ``"per_agent"`` the critic gives one value per agent token
(:class:`agents.models.RecoveryAgentCritic`) and the functions here give each agent its own
advantage and loss. Notation: A agents per step, CAV slots then lights (the order of the encoder's
tokens and of :func:`agent_log_probs`); m_t^i = 1 where agent i is present at step t (a CAV slot
holds a vehicle; lights always are); r_t the team reward of step t; d_t / k_t the step's done /
terminated flags (of the next state).

* team value of a step: V_t = sum_i m_t^i v_t^i / sum_i m_t^i, ``empty`` where no agent is present
  (the trainer passes the running mean of the value targets: what the critic's 0 means);
* agent i's value sequence: u_t^i = v_t^i where present, V_t where absent (every agent's value
  estimates the same team return, so a slot that empties - or passes to another vehicle - still has
  a bootstrap), and u'_t^i the same at the next state (from the next observations);
* GAE per agent, the joint path's gamma and lambda: delta_t^i = r_t + gamma (1 - k_t) u'_t^i - u_t^i,
  A_t^i = delta_t^i + gamma lambda (1 - d_t) A_{t+1}^i (A = 0 past the batch's end), value target
  u_t^i + A_t^i;
* per minibatch the present agents' advantages are normalised together (mean 0, std 1);
* surrogate: r_t^i = exp(logp_i - logp_i_old), L = -sum m min(r A, clip(r, 1 - eps, 1 + eps) A) / sum m
  over the minibatch's present (step, agent) pairs - the actor's steps are those under recovery
  control, as with the joint advantage;
* value loss: 0.5 sum m (v - target)^2 / sum m in normalised units, over every step.

On one team reward the per-agent advantages share the team advantage's expectation (each v^i
estimates the same return); they differ from it by each baseline's error and, through the ratio, by
clipping each agent on its own.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives.value.functional import generalized_advantage_estimate

from agents.models import KINDS, presence


def agent_log_probs(dist, steps) -> tuple[torch.Tensor, torch.Tensor]:
    """Each agent's log-probability of its action and its presence, all heads side by side: ([B, A],
    [B, A]); an empty slot has log-probability 0 and presence 0."""
    lps, present = [], []
    for key, d in dist.dists.items():
        lps.append(d.log_prob(steps[key]).reshape(d.present.shape))
        present.append(d.present)
    return torch.cat(lps, -1), torch.cat(present, -1)


def agent_presence(td: TensorDictBase, groups: tuple[str, ...]) -> torch.Tensor:
    """m [..., A] (bool) from the groups' observations in ``td``: CAV slots by their present flag, then
    lights (always present)."""
    return torch.cat([presence(g, td[g, "observation"]) for g in KINDS if g in groups], dim=-1)


def team_value(value: torch.Tensor, present: torch.Tensor, empty: float | torch.Tensor = 0.0) -> torch.Tensor:
    """V [..., 1] = sum_i m^i v^i / sum_i m^i of ``value`` [..., A] over the ``present`` [..., A]
    agents; ``empty`` where none is present."""
    m = present.to(value.dtype)
    n = m.sum(-1, keepdim=True)
    mean = (value * m).sum(-1, keepdim=True) / n.clamp(min=1.0)
    return torch.where(n > 0, mean, torch.as_tensor(empty, dtype=value.dtype, device=value.device))


def fill_absent(value: torch.Tensor, present: torch.Tensor, empty: float | torch.Tensor = 0.0) -> torch.Tensor:
    """u [..., A]: ``value`` where the agent is present, the team value (:func:`team_value`) where not."""
    return torch.where(present, value, team_value(value, present, empty).expand_as(value))


def agent_gae(reward: torch.Tensor, value: torch.Tensor, next_value: torch.Tensor, present: torch.Tensor,
              next_present: torch.Tensor, done: torch.Tensor, terminated: torch.Tensor, gamma: float, lmbda: float,
              empty: float | torch.Tensor = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantage, value target), each [..., T, A]: GAE per agent on the shared team reward.

    ``reward``, ``done``, ``terminated``: [..., T, 1] (the team's, of step t's transition);
    ``value`` / ``present``: [..., T, A] at step t's state, ``next_value`` / ``next_present`` the
    same at its next state; time is dim -2. Absent agents take the team value (:func:`fill_absent`,
    ``empty`` where no agent is present), then each agent's sequence goes through TorchRL's
    ``generalized_advantage_estimate`` (the module docstring has the recursion). Entries of absent
    agents are defined but mean nothing: callers mask them with ``present``.
    """
    u = fill_absent(value, present, empty)
    u_next = fill_absent(next_value, next_present, empty)
    shape = u.shape
    return generalized_advantage_estimate(gamma, lmbda, u, u_next, reward.expand(shape), done.expand(shape),
                                          terminated.expand(shape))


@torch.no_grad()
def write_agent_gae(data: TensorDictBase, critic, groups: tuple[str, ...], gamma: float, lmbda: float) -> None:
    """Per-agent GAE over a collected batch [..., T], written into it: ``agent_value`` (the critic's,
    return units), ``agent_present``, ``agent_advantage`` and ``agent_value_target`` [..., T, A].
    ``critic`` is the ``agent_value`` module of :func:`agents.policy.build_modules`; the team reward
    is ``("next", "team_reward")``; where no agent is present the team value is the critic's running
    mean of the value targets."""
    critic(data)
    nxt = critic(data.get("next"))
    present, next_present = agent_presence(data, groups), agent_presence(nxt, groups)
    adv, target = agent_gae(data["next", "team_reward"], data["agent_value"], nxt["agent_value"], present,
                            next_present, data["next", "done"], data["next", "terminated"], gamma, lmbda,
                            empty=critic.module.mean)
    data.set("agent_present", present)
    data.set("agent_advantage", adv)
    data.set("agent_value_target", target)


def normalize_advantage(advantage: torch.Tensor, present: torch.Tensor | None = None) -> torch.Tensor:
    """Advantages normalised over a minibatch: (A - mean) / std (std with Bessel's correction, at least
    1e-6). Without ``present``, over every entry (the step's shared advantage, [B, 1]); with it
    ([B, A]), over the present entries only, absent ones set to 0. One entry or none: unchanged."""
    if present is None:
        return (advantage - advantage.mean()) / advantage.std().clamp(min=1e-6) if advantage.numel() > 1 else advantage
    m = present.to(advantage.dtype)
    n = m.sum()
    if n <= 1:
        return advantage * m
    mean = (advantage * m).sum() / n
    std = (((advantage - mean) * m).pow(2).sum() / (n - 1)).sqrt()
    return (advantage - mean) / std.clamp(min=1e-6) * m


def clipped_surrogate(log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantage: torch.Tensor,
                      present: torch.Tensor, clip_epsilon: float) -> dict[str, torch.Tensor]:
    """PPO's clipped surrogate with one ratio per agent: ``loss_objective``, ``kl`` and ``clip_fraction``.

    ``log_prob``, ``old_log_prob``, ``present``: [B, A]; ``advantage``: [B, A] (each agent's own) or
    [B, 1] (the step's, shared). With r = exp((logp - logp_old) m):
    loss = -sum m min(r A, clip(r, 1 - eps, 1 + eps) A) / sum m; kl = sum m (r - 1 - log r) / sum m
    (the k3 estimator); clip_fraction = sum m [|r - 1| > eps] / sum m (``kl`` and ``clip_fraction``
    without gradients)."""
    present = present.to(log_prob.dtype)
    log_ratio = (log_prob - old_log_prob) * present
    ratio = log_ratio.exp()
    eps = clip_epsilon
    surrogate = torch.minimum(ratio * advantage, ratio.clamp(1.0 - eps, 1.0 + eps) * advantage)
    n = present.sum().clamp(min=1.0)
    with torch.no_grad():
        kl = ((ratio - 1.0 - log_ratio) * present).sum() / n
        clipped = (((ratio - 1.0).abs() > eps).to(ratio.dtype) * present).sum() / n
    return {"loss_objective": -(surrogate * present).sum() / n, "clip_fraction": clipped, "kl": kl}


def agent_value_loss(pred: torch.Tensor, target: torch.Tensor, present: torch.Tensor, old: torch.Tensor | None = None,
                     clip: float = 0.0) -> torch.Tensor:
    """0.5 sum m (v - target)^2 / sum m over the present agents ([B, A] each, normalised units); with
    ``clip`` > 0 and ``old`` (the collecting critic's values) PPO's value clip: the larger of the
    squared errors of v and of old + clip(v - old, -clip, clip)."""
    m = present.to(pred.dtype)
    loss = (pred - target).pow(2)
    if clip and old is not None:
        clipped = old + (pred - old).clamp(-clip, clip)
        loss = torch.maximum(loss, (clipped - target).pow(2))
    return 0.5 * (loss * m).sum() / m.sum().clamp(min=1.0)
