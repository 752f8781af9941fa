"""The team spread: one exploration noise all CAVs of a step share (``team_spread``, TeamTanhNormal)."""

from __future__ import annotations

import json

import pytest

torch = pytest.importorskip("torch")

from torch.distributions import MultivariateNormal  # noqa: E402

from agents.config import load_train_config  # noqa: E402
from agents.evaluate import CheckpointPolicy, load_policy_source  # noqa: E402
from agents.policy import TeamTanhNormal  # noqa: E402
from agents.train import main  # noqa: E402
from mixedautonomy_env.config import ConfigError  # noqa: E402

HIGH = 3.0
TEAM = 0.4


def _dist(seed: int = 0):
    torch.manual_seed(seed)
    loc = torch.randn(4, 5, 1) * 0.3
    scale = torch.rand(4, 5, 1) * 0.3 + 0.1
    present = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0], [1, 0, 1, 0, 1]], dtype=torch.bool)
    return TeamTanhNormal(loc, scale, present, torch.tensor(TEAM).expand(4, 5, 1), low=-HIGH, high=HIGH)


def test_the_joint_log_probability_is_the_correlated_gaussian_one():
    """Summed over slots, the log-probability is a Gaussian with covariance diag(scale^2) + team^2 11^T
    over the present slots (pre-tanh) less the tanh's Jacobian; empty slots add nothing; sampling and
    scoring agree; the deterministic action is still tanh(loc) on the bounds."""
    dist = _dist()
    value, lp = dist.sample_and_log_prob()
    assert torch.allclose(lp, dist.log_prob(value), atol=1e-4)
    pre = torch.atanh(value / HIGH)
    for b in range(4):
        idx = dist.present[b].nonzero()[:, 0]
        if len(idx) == 0:
            assert float(lp[b].abs().sum()) == 0.0
            continue
        u, s2 = pre[b, idx, 0], dist.scale[b, idx, 0].pow(2)
        cov = torch.diag(s2) + TEAM ** 2 * torch.ones(len(idx), len(idx))
        jac = torch.log(HIGH * (1 - torch.tanh(u).pow(2))).sum()
        ref = MultivariateNormal(dist.loc[b, idx, 0], cov).log_prob(u) - jac
        assert float(lp[b].sum()) == pytest.approx(float(ref), abs=1e-4)
        assert float(lp[b][dist.present[b] == 0].abs().sum()) == 0.0
    assert torch.allclose(dist.deterministic_sample, HIGH * torch.tanh(dist.loc))


def test_the_team_noise_is_shared():
    """Pre-tanh draws of two present slots correlate by team^2 / sqrt((s1^2 + team^2)(s2^2 + team^2))."""
    dist = _dist()
    pre = torch.atanh(dist.sample((20_000,))[:, 1, :2, 0] / HIGH)
    s2 = dist.scale[1, :2, 0].pow(2)
    expected = TEAM ** 2 / float(torch.sqrt((s2[0] + TEAM ** 2) * (s2[1] + TEAM ** 2)))
    assert float(torch.corrcoef(pre.T)[0, 1]) == pytest.approx(expected, abs=0.03)
    assert expected > 0.5


def test_a_team_run_trains_starts_at_nominal_and_its_checkpoint_evaluates(tmp_path):
    """pz-train with ``team_spread`` learns the shared scale as a parameter that starts at the
    configured spread; the fresh policy's deterministic actions are nominal; the checkpoint loads for
    pz-eval. Bad settings are clear errors."""
    cfg = tmp_path / "team.toml"
    cfg.write_text("team_spread = 1.5\nframes_per_batch = 300\nepochs = 1\nminibatch = 64\neval_episodes = 1\n"
                   "[model]\ndim = 16\nheads = 2\nff_dim = 16\nhidden = 16\n")
    main(["--algo", "ppo-attn", "--scenario", "figure_eight_1", "--frames", "300", "--seed", "3",
          "--out", str(tmp_path / "run"), "--config", str(cfg), "--quiet"])
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["train"]["team_spread"] == 1.5 and saved["train"]["model"]["team"] is True
    policy = CheckpointPolicy(load_policy_source(tmp_path / "run" / "checkpoints" / "final.pt"))
    team = float(policy.module.net.team_scale())  # pre-tanh: 1.5 m/s^2 / 3 at the start
    assert 0.3 < team < 0.7
    with pytest.raises(ConfigError, match="team_spread needs ratio"):
        load_train_config("ppo", cfg, {"ratio": "agent"})
    with pytest.raises(ConfigError, match="team_spread must be >= 0"):
        load_train_config("ppo", cfg, {"team_spread": -1.0})


def test_a_fresh_team_actor_is_nominal():
    """With a team spread the deterministic CAV action of a fresh actor is still exactly 0.0."""
    from agents.models import ModelConfig
    from agents.policy import actor_network, build_modules

    actor, _ = build_modules(ModelConfig(dim=16, heads=2, ff_dim=16, hidden=16, team=True), ("cav",), (-3.0, 3.0),
                             init_spread=0.3, team_spread=1.5)
    net = actor_network(actor)
    assert float(net.team_scale()) == pytest.approx(0.5, abs=1e-3)
    loc, _, _ = net(torch.rand(2, 4, 9), torch.zeros(2, 0, 11))
    assert float(loc.abs().max()) == 0.0
