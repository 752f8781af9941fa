"""Training configuration: a frozen dataclass loaded from ``configs/train/<algo>.toml``.

The paper's Table 2 (GAE lambda 0.9, clip 0.3, entropy 0.01, 10 SGD epochs, minibatch 64, Adam at
5e-4) is where we started; on this problem it was unstable (issue 10: the entropy bonus drove the
CAV head to uniform noise, ~140 gradient steps per 1500-frame batch overshot the policy by KL up to
0.17, and gamma 0.99 / lambda 0.9 at 0.1 s steps looked about 1 s ahead while a recovery window
lasts 14-170 s). The defaults now are a PPO that starts at nominal and stays near it unless the
advantages say otherwise:

* **Start at nominal** (``init_spread``, ``init_follow``): the CAV head's location output starts at
  exactly 0 (last-layer weights and bias zeroed), so the deterministic action - tanh of the location,
  the TanhNormal's median - is a residual of exactly 0.0 m/s^2, which the env reads as "no command"
  (SUMO's IDM, bit for bit as no recovery); its spread starts at ``init_spread`` 0.3 m/s^2 (the
  scale bias; scale weights zeroed). The light head starts with zero last-layer weights and the bias
  (log(p (K-1) / (1-p)), 0, 0): p(follow the programme) = ``init_follow`` in every state, so its
  argmax - the evaluation's rule - is FOLLOW, the nominal programme.
* **Per-head entropy** (``entropy_cav``, ``entropy_tl``): each multiplies the joint entropy of its
  head (the sum over its present agents); 0 for the continuous CAV head (a bonus there only widens
  the noise: the old 0.01 took 7 CAVs to 12.37 of a possible 12.54 nats), 0.01 for the lights.
* **Trust region**: clip 0.2, ``epochs`` 4 of minibatches of 256, and KL early stopping - the actor
  stops for the rest of the batch once the approximate KL to the collecting policy (k3 estimator,
  mean over the minibatch: E[r - 1 - log r]) exceeds ``kl_target`` 0.02 before a step. The actor's
  learning rate starts at ``lr`` 1e-4 and adapts by the KL (``lr_adapt``: / 1.5 after a batch that
  hit the target, x 1.5 after one that ended below half of it, within [1e-5, 1e-3]): one Adam step
  moves the narrow CAV TanhNormal (spread 0.3 m/s^2 on a +-3 range) much further in KL than the
  lights' categorical, so one fixed rate either stops the figure eight after one step per batch (3e-4:
  KL 0.025-0.05 per step) or leaves the grid's lights nearly still (1e-4: KL 0.002 per batch).
* **One ratio for the joint action** (``ratio = "joint"``, the default) or one per agent
  (``ratio = "agent"``, MAPPO-style: each present agent's ratio is clipped on its own, the surrogate,
  clip fraction and KL are means over present agents; the per-agent log-probabilities of the
  collecting policy are recomputed before the update, exactly: they sum to the stored joint one).
  The per-agent form was tried on the figure eight for issue 10 (``docs/learning/probes_2026-12-16``):
  it moved the policy no further (per-agent KL 0.0002-0.0055 per batch at ``lr_max``, never the
  target) and did not beat no recovery on validation seeds, so the joint ratio stays the default.
* **One advantage for the team** (``advantage = "joint"``, the default: GAE on the team reward with
  one centralized value, every agent's action credited with the step's team advantage) or **one per
  agent** (``advantage = "per_agent"``, MAPPO-style; :mod:`agents.advantages` has the formulas): the
  critic puts one value head on every agent's output token (CAV slots, then lights; the same encoder,
  the pooled feature beside each token; empty slots masked), GAE runs per agent on the shared team
  reward with the same gamma / lambda, each agent's own value its baseline (an absent agent's value
  is the team's, the mean over the agents present, so a slot that empties or changes vehicle still
  bootstraps), and the surrogate is per agent: each present agent's ratio clipped, times its own
  advantage (normalised per minibatch over the present agents), averaged over present agents and
  over the steps under recovery control; the value loss is per present agent. It needs
  ``ratio = "agent"`` (a per-agent advantage multiplies a per-agent ratio) and so ``team_spread = 0``.
  On one team reward every agent's value estimates the same team return, so the per-agent
  advantages have the team's expectation: they differ by each baseline's error and by the per-agent
  clipping, not by a counterfactual credit. Evaluation and export are unchanged (only the critic and
  the loss differ). Issue 26 (item 2): compared with the joint advantage on validation seeds
  (``pz-study --plan credit_v5``, 2026-12-22, ``docs/training.md``) it did not beat it - without the
  team spread neither credit form learns on merge_1 or figure_eight_1 - so "joint" stays the default.
* **Separate actor and critic** (their networks share no parameters): one Adam with a group each
  (actor ``lr``, ``critic_lr`` 1e-3, eps 1e-5), gradients clipped per network at ``max_grad_norm``
  15 / ``critic_max_grad_norm`` 10, so that only outliers are clipped (pre-clip norms are logged;
  at the start the actor's are 1-16, median ~6, on the figure eight - the log-probability gradient
  grows as 1 / spread - and 0.2-1.0 on the grid).
* **Advantages** normalised per minibatch (over the steps the actor trains on); **values**
  normalised PopArt-style (running mean and std of the value targets, each batch weighing
  ``value_norm_decay`` 0.3; from the second batch on the last critic layer is rescaled so its outputs
  are preserved - rescaling the untrained critic's outputs on the first would shrink its last layer
  and stall it on the mean for ~200 steps); optional value clip ``value_clip`` (0 = off).
* **Which steps**: GAE runs over whole trajectories; the critic is fit on every step (controlled or
  not: it bootstraps through both), the actor only on the steps whose actions were applied (under
  recovery control, ``recovery_steps_only``).
* **Training crash weight** (``crash_weight``, default: the family's): the crash weight of the
  training reward only; evaluation scores with the family's reward and counts crashes itself. On the
  figure eight a crash is -100, ~500 times the nominal step reward, and swamps the critic's targets;
  ``crash_weight = 1`` with a 5-s horizon gave the critic an explained variance of 0.8-0.9 instead of ~0,
  but the policy gained only +0.04 km/h at 60 000 frames and not more at 187 500
  (``docs/learning/probes_2026-12-16``, section 4), so the default stays the family's.
* **Team spread** (``team_spread``, m/s^2, default 0 = off): an exploration noise that all CAVs of a
  step share, on top of each one's own (``init_spread``): pre-tanh, CAV i plays
  loc_i + scale_i e_i + team z with one z per step (:class:`agents.policy.TeamTanhNormal`; the team
  scale is one learned parameter, the joint log-probability is exact). The figure eight's and the
  merge's headroom is one push of the whole team (+1 m/s^2), and a gain that needs every CAV to push
  is hard to find with independent noise: the reward credits no single CAV for it, and moving all
  means together costs n times the KL. With 1.0 (and ``hold``) every training seed tried climbed to
  a push of +1.0 (merge) to +1.7 m/s^2 (figure eight), where the same runs without it stayed at
  +0.00 to +0.42 (``docs/learning/probes_2026-12-17``, section 4); on held-out seeds ppo-attn then
  beat no recovery on both families, seen and unseen (``docs/results_v4.md``, the second learning
  study). It is off in the algo defaults (runs and studies begun without it keep their settings) and
  on in the figure eight's and the merge's per-family defaults (below). The deterministic
  action is unchanged (tanh of the location), so evaluation and export see no difference. Needs the
  joint ratio.
* **Decision interval** (``hold``, default 1): the policy acts once per ``hold`` env steps and its
  actions are held in between (:class:`mixedautonomy_env.wrappers.ActionHold`; a decision ends
  early when a recovery window opens or closes, so each window starts with a fresh decision). Frames
  are then decisions and gamma / lambda follow the decision's length (``hold`` x the step).
  Evaluation holds the same way: ``pz-eval`` and the learning curves read ``hold`` from the
  checkpoint or the ``.pt2`` program's metadata, and so does the leaderboard's scoring (up to its
  ``MAX_HOLD``). The per-family defaults below set it on the figure eight and the merge.
* **Discounts in seconds** (``horizon_s`` per family): gamma = 1 - step / H and the GAE horizon is
  half of it, gamma x lambda = 1 - 2 step / H, so every family looks the same time ahead whatever its
  step length. ``gamma`` / ``lmbda`` in a TOML override the derived values.

  =============  ======  ====  =======  =======  ===========================================
  family         step s  H s   gamma    lambda   median window (no recovery, seeds 1000-1049)
  =============  ======  ====  =======  =======  ===========================================
  figure_eight   0.1     20    0.995    0.9950   14 s
  merge          1.0     30    0.9667   0.9655   105 s
  bottleneck     0.5     30    0.9833   0.9831   (not measured)
  grid           1.0     40    0.975    0.9744   166 s
  =============  ======  ====  =======  =======  ===========================================

  H is about the time an action's effect takes to play out, capped for variance: a figure-eight
  window is ~14 s; on the grid a light decision plays out over one green (38 s) and its yellow.

* **Imitation start** (``imitation_episodes``, default 0 = off; :mod:`agents.imitation`): the actor
  is first fit to the family's expert (behaviour cloning on the expert's decisions inside recovery
  windows of the first ``imitation_episodes`` seeds of the run's pool), then PPO goes on from there.
  For recoveries that need a held sequence of actions, which per-step exploration does not find: the
  bottleneck's ramp meter; on the figure eight it also ends nearer the expert (both per-family
  defaults, ``docs/learning/probes_2026-12-22``).

**Per-family defaults** (``configs/train/families/<family>.toml``, :func:`family_defaults`): what the
probes found to learn on a family - on the figure eight and the merge a team spread and a decision
interval (``hold``), on the figure eight a training crash weight of 1 and a 5-s horizon, on the
figure eight and the bottleneck an imitation start - and each family's budget (``frames``).
``pz-train --scenario S`` applies S's family's file over the algo's, so a plain run uses them;
``--config`` and ``--frames`` override them and ``--no-family-defaults`` drops them (Table 2's
protocol: ``pz-study --plan paper``).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agents import ALGOS
from agents.models import ModelConfig
from mixedautonomy_env.config import ConfigError, build_config, expand_dotted, merge_tables
from mixedautonomy_env.scenarios import config_dir


@dataclass(frozen=True)
class Horizons:
    """The effective discount horizon in seconds per family (gamma = 1 - step / H)."""

    figure_eight: float = 20.0
    merge: float = 30.0
    bottleneck: float = 30.0
    grid: float = 40.0
    sumo: float = 40.0  # your own network (docs/from_sumo.md): as the grid, its lights' time scale


@dataclass(frozen=True)
class TrainConfig:
    """One training run's settings (frames are env steps)."""

    algo: Literal["ppo-attn", "ppo"]
    frames: int = 187_500  # total env steps collected (Table 2: horizon x 250 episodes; merge: 750 x 250)
    frames_per_batch: int = 3000  # 4 figure-eight episodes, ~540 controlled steps
    epochs: int = 4  # SGD passes per batch (at most: KL early stopping may end the actor's sooner)
    minibatch: int = 256  # steps per gradient step (actor: controlled steps; critic: all steps)
    lr: float = 1e-4  # actor, at the start (lr_adapt moves it by the KL)
    lr_adapt: bool = True  # actor lr / 1.5 after a batch that hit kl_target, x 1.5 after one below half of it
    lr_min: float = 1e-5
    lr_max: float = 1e-3
    critic_lr: float = 1e-3
    adam_eps: float = 1e-5
    gamma: float | None = None  # None: derived from horizon_s and the step length
    lmbda: float | None = None  # None: gamma x lambda = 1 - 2 step / H (GAE looks half as far)
    horizon_s: Horizons = field(default_factory=Horizons)
    clip_epsilon: float = 0.2
    # "agent": one ratio per agent (MAPPO-style: each agent's ratio clipped on its own, the surrogate,
    # the clip fraction and the KL are means over present agents); "joint": one ratio of the joint
    # action of all agents (TorchRL's ClipPPOLoss on the summed log-probability)
    ratio: Literal["agent", "joint"] = "joint"
    # "joint": GAE on the team reward with one centralized value (the step's team advantage for every
    # agent); "per_agent": one value per agent token, GAE per agent, each agent's ratio times its own
    # advantage (agents.advantages; MAPPO-style). Needs ratio = "agent" and team_spread = 0.
    advantage: Literal["joint", "per_agent"] = "joint"
    kl_target: float = 0.02  # the actor stops for the batch once the approximate KL exceeds this (0: never)
    entropy_cav: float = 0.0  # entropy coefficient of the CAV head (joint entropy of its agents)
    entropy_tl: float = 0.01  # ... of the light head
    max_grad_norm: float = 15.0  # actor gradient clip (0: none)
    critic_max_grad_norm: float = 10.0  # (0: none)
    value_clip: float = 0.0  # PPO value clip in normalised units (0: off)
    value_norm_decay: float = 0.3  # weight of each batch in the running return statistics
    init_spread: float = 0.3  # m/s^2: initial spread of the CAV residual (TanhNormal scale x half range)
    init_follow: float = 0.8  # initial probability of FOLLOW (light action 0) in every state
    # m/s^2: initial spread of an exploration noise all CAVs of a step share (policy.TeamTanhNormal; a
    # learned scalar); 0 = off, every CAV's noise independent. Needs ratio = "joint".
    team_spread: float = 0.0
    act_only_on_faults: bool = True  # the env's gate: actions apply only inside recovery windows
    recovery_steps_only: bool = True  # the actor trains on the steps under recovery control only
    # reward per crash in training episodes (>= 0; None: the family's reward.crash_weight, e.g. 100 on the
    # figure eight). Evaluation always scores with the family's reward and counts crashes itself.
    crash_weight: float | None = None
    # training episodes: "windows" hands over when the first recovery window opens and ends 20 s after
    # one closes (env ``episode`` overrides: most collected steps are recovery steps); "full" = whole
    # episodes. Evaluation always runs whole episodes.
    episodes: Literal["windows", "full"] = "windows"
    # env steps each decision is held for (the decision interval, in env steps; mixedautonomy_env's
    # ActionHold): the policy acts once per `hold` steps, a decision ending early when a recovery window
    # opens or closes. Frames are decisions; gamma and lambda follow the decision's length. Evaluation
    # holds the same way (pz-eval and the learning curves read it from the checkpoint or the .pt2).
    hold: int = 1
    # training episodes cycle through this many seeds (from 100000 + 1000 x run seed, disjoint from every
    # evaluation seed) so each seed's fault-free twin is computed once; 0 = a fresh seed every episode
    seed_pool: int = 64
    # an imitation start (agents.imitation): before PPO the actor is fit to the family's expert on this
    # many training episodes (the run's first training seeds, those the pool starts with; 0 = off, PPO
    # starts from nominal), for imitation_epochs passes at imitation_lr (Adam)
    imitation_episodes: int = 0
    imitation_epochs: int = 30
    imitation_lr: float = 1e-3
    checkpoint_every: int = 5  # batches between checkpoints
    eval_episodes: int = 5  # final evaluation episodes
    curve_every: int = 0  # batches between validation evaluations for the learning curves (0: none)
    curve_episodes: int = 2  # validation episodes each time (seeds 90000+, agents.validation)
    eval_seed: int = 10_000  # their first seed
    model: ModelConfig = field(default_factory=ModelConfig)


def discounts(cfg: TrainConfig, family: str, step_length: float) -> tuple[float, float]:
    """(gamma, lambda) of a run: the config's if set, else from the family's horizon in seconds."""
    horizon = getattr(cfg.horizon_s, family)
    if horizon <= 2 * step_length:
        raise ConfigError(f"horizon_s.{family} must exceed two steps ({2 * step_length:g} s), got {horizon:g}")
    gamma = cfg.gamma if cfg.gamma is not None else 1.0 - step_length / horizon
    lmbda = cfg.lmbda if cfg.lmbda is not None else min(1.0, (1.0 - 2.0 * step_length / horizon) / gamma)
    return gamma, lmbda


def family_defaults_path(family: str) -> Path:
    """``configs/train/families/<family>.toml``: the training defaults of a family's variants (it need
    not exist: a family without one trains with the algo's defaults)."""
    return config_dir() / "train" / "families" / f"{family}.toml"


def family_defaults(family: str) -> dict[str, Any]:
    """The table of :func:`family_defaults_path` (empty where the family has none)."""
    path = family_defaults_path(family)
    data = _read(path) if path.is_file() else {}
    if "algo" in data:
        raise ConfigError(f"{path}: a family's defaults apply to every algo; remove 'algo'")
    return data


def load_train_config(algo: str, path: str | Path | None = None, overrides: dict[str, Any] | None = None,
                      family: str | None = None) -> TrainConfig:
    """The defaults of ``algo``, then ``family``'s training defaults (:func:`family_defaults`; None:
    none), then the TOML file at ``path``, then ``overrides`` (dotted or nested).

    ``pz-train --scenario S`` passes S's family, so a plain run uses the settings that learn there.
    Unknown keys and wrong types raise :class:`ConfigError`; ``algo`` must match the file's.
    """
    if algo not in ALGOS:
        raise ConfigError(f"unknown algo {algo!r}; choose one of {', '.join(ALGOS)}")
    data = _read(config_dir() / "train" / f"{algo.replace('-', '_')}.toml")
    if family is not None:
        data = merge_tables(data, family_defaults(family))
    if path is not None:
        extra = _read(Path(path))
        if extra.get("algo", algo) != algo:
            raise ConfigError(f"{path} is a config for {extra['algo']!r}, not {algo!r}")
        data = merge_tables(data, extra)
    if overrides:
        data = merge_tables(data, expand_dotted(overrides))
    data["algo"] = algo
    data.setdefault("model", {})["attention"] = algo == "ppo-attn"
    cfg = build_config(TrainConfig, data)
    for name in ("frames", "frames_per_batch", "epochs", "minibatch", "checkpoint_every", "curve_episodes", "hold"):
        if getattr(cfg, name) <= 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(cfg, name)}")
    if cfg.gamma is not None and not 0 < cfg.gamma <= 1 or cfg.lmbda is not None and not 0 <= cfg.lmbda <= 1:
        raise ConfigError("gamma must be in (0, 1] and lmbda in [0, 1]")
    if not 0 < cfg.lr_min <= cfg.lr <= cfg.lr_max or cfg.critic_lr <= 0:
        raise ConfigError("need 0 < lr_min <= lr <= lr_max and critic_lr > 0")
    for name in ("kl_target", "entropy_cav", "entropy_tl", "value_clip", "max_grad_norm", "critic_max_grad_norm"):
        if getattr(cfg, name) < 0:
            raise ConfigError(f"{name} must be >= 0, got {getattr(cfg, name)}")
    if cfg.crash_weight is not None and cfg.crash_weight < 0:
        raise ConfigError(f"crash_weight must be >= 0 (a cost) or left out for the family's, got {cfg.crash_weight}")
    if not 0 < cfg.value_norm_decay <= 1 or cfg.init_spread <= 0 or not 0 < cfg.init_follow < 1:
        raise ConfigError("value_norm_decay must be in (0, 1], init_spread > 0 and init_follow in (0, 1)")
    if cfg.imitation_episodes < 0 or cfg.imitation_epochs <= 0 or cfg.imitation_lr <= 0:
        raise ConfigError("need imitation_episodes >= 0 (0 = no imitation start), imitation_epochs > 0 and "
                          f"imitation_lr > 0, got {cfg.imitation_episodes}, {cfg.imitation_epochs}, {cfg.imitation_lr}")
    if cfg.team_spread < 0:
        raise ConfigError(f"team_spread must be >= 0 (m/s^2; 0 = off), got {cfg.team_spread}")
    if cfg.advantage == "per_agent" and cfg.team_spread > 0:
        raise ConfigError('advantage = "per_agent" needs team_spread = 0: with a shared noise the agents\' actions '
                          'are not independent, so there is no per-agent probability for its per-agent ratio')
    if cfg.advantage == "per_agent" and cfg.ratio != "agent":
        raise ConfigError('advantage = "per_agent" needs ratio = "agent": each agent\'s own advantage multiplies '
                          'its own ratio')
    if cfg.team_spread > 0 and cfg.ratio != "joint":
        raise ConfigError('team_spread needs ratio = "joint": with a shared noise the agents\' actions are not '
                          'independent, so there is no per-agent probability to clip')
    return cfg


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
