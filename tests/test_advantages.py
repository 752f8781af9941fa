"""``advantage = "per_agent"`` (agents.advantages): the per-agent GAE and surrogate equal their formulas
on hand-made cases, ``advantage = "joint"`` trains exactly as before the option existed, and a tiny
per-agent pz-train run completes and its checkpoint evaluates."""

from __future__ import annotations

import csv
import json
import math
import tempfile
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from tensordict.nn import set_composite_lp_aggregate  # noqa: E402

from agents.advantages import (  # noqa: E402
    agent_gae,
    agent_log_probs,
    agent_value_loss,
    clipped_surrogate,
    normalize_advantage,
    team_value,
)
from agents.config import load_train_config  # noqa: E402
from agents.models import ModelConfig, RecoveryAgentCritic  # noqa: E402
from agents.policy import build_modules  # noqa: E402
from mixedautonomy_env.config import ConfigError  # noqa: E402

DATA = Path(__file__).parent / "data"
GAMMA, LMBDA = 0.9, 0.8


def _gae_case():
    """3 agents, 5 steps; agent 2 is absent at step 2 (so absent at step 1's next state too); the
    episode terminates at step 2 (steps 3-4 are the next episode); step 4 is the batch's last."""
    reward = torch.tensor([1.0, 0.5, -1.0, 2.0, 0.0]).reshape(5, 1)
    value = torch.tensor([[1.0, 2.0, 3.0], [0.5, 1.5, 2.5], [0.0, 1.0, 9.0], [2.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    present = torch.ones(5, 3, dtype=torch.bool)
    present[2, 2] = False  # its value 9.0 must not be read
    # the next state's values: step t+1's where the episode goes on; step 2's is the terminal state
    # (not read: terminated); step 4 bootstraps from 0.5
    next_value = torch.cat([value[1:3], torch.full((1, 3), 7.0), value[4:], torch.full((1, 3), 0.5)])
    next_present = torch.cat([present[1:3], torch.ones(1, 3, dtype=torch.bool), present[4:],
                              torch.ones(1, 3, dtype=torch.bool)])
    done = torch.tensor([False, False, True, False, False]).reshape(5, 1)
    return reward, value, next_value, present, next_present, done


def test_the_per_agent_gae_is_the_hand_computation():
    reward, value, next_value, present, next_present, done = _gae_case()
    adv, target = agent_gae(reward, value, next_value, present, next_present, done, done, GAMMA, LMBDA)
    g, gl = GAMMA, GAMMA * LMBDA
    team2 = (0.0 + 1.0) / 2  # step 2's team value: the mean over the agents present (0 and 1)
    # delta_t^i = r_t + gamma (1 - terminated_t) u'_t^i - u_t^i, agent by agent (columns)
    d0 = [1.0 + g * 0.5 - 1.0, 1.0 + g * 1.5 - 2.0, 1.0 + g * 2.5 - 3.0]
    d1 = [0.5 + g * 0.0 - 0.5, 0.5 + g * 1.0 - 1.5, 0.5 + g * team2 - 2.5]  # agent 2 absent next: the team's
    d2 = [-1.0 - 0.0, -1.0 - 1.0, -1.0 - team2]  # terminated: no bootstrap; agent 2's own value is the team's
    d3 = [2.0 + g * 1.0 - 2.0, 2.0 + g * 1.0 - 1.0, 2.0 + g * 1.0 - 0.0]
    d4 = [0.0 + g * 0.5 - 1.0, 0.0 + g * 0.5 - 1.0, 0.0 + g * 0.5 - 1.0]
    # A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}: the done at step 2 cuts the trace
    a4 = d4
    a3 = [d + gl * a for d, a in zip(d3, a4)]
    a2 = d2
    a1 = [d + gl * a for d, a in zip(d1, a2)]
    a0 = [d + gl * a for d, a in zip(d0, a1)]
    expected = torch.tensor([a0, a1, a2, a3, a4])
    assert torch.allclose(adv, expected, atol=1e-6)
    assert [round(float(x), 4) for x in adv[:, 2]] == [-1.6436, -2.63, -1.5, 2.504, -0.55]  # agent 2 by hand
    u = value.clone()
    u[2, 2] = team2
    assert torch.allclose(target, expected + u, atol=1e-6), "target = advantage + the agent's value (or the team's)"
    # a leading batch dim (several workers) treats each trajectory on its own
    two = agent_gae(*(torch.stack([x, x]) for x in (reward, value, next_value, present, next_present, done, done)),
                    GAMMA, LMBDA)[0]
    assert torch.allclose(two[0], adv) and torch.allclose(two[1], adv)


def test_the_team_value_of_a_step_without_agents_is_the_given_one():
    value = torch.tensor([[1.0, 3.0], [5.0, 7.0]])
    present = torch.tensor([[True, True], [False, False]])
    assert team_value(value, present, empty=-2.0).tolist() == [[2.0], [-2.0]]


def test_the_per_agent_surrogate_is_its_formula():
    eps = 0.2
    ratio = torch.tensor([[1.5, 0.9, 1.0], [0.7, 1.1, 3.0]])
    old = torch.tensor([[-1.0, -2.0, -0.5], [-3.0, -1.0, 0.0]])
    present = torch.tensor([[True, True, True], [True, True, False]])
    lp = torch.where(present, old + ratio.log(), torch.zeros(()))  # an absent agent's log-probability is 0
    old = torch.where(present, old, torch.zeros(()))
    adv = torch.tensor([[1.0, -2.0, 0.5], [-1.0, 3.0, 100.0]])
    out = clipped_surrogate(lp, old, adv, present, eps)
    # min(r A, clip(r, 0.8, 1.2) A) per present agent: 1.5 -> 1.2 x 1; 0.9 x -2; 1.0 x 0.5; 0.7 -> 0.8 x -1; 1.1 x 3
    terms = [min(1.5 * 1.0, 1.2 * 1.0), min(0.9 * -2.0, 0.9 * -2.0), 0.5, min(0.7 * -1.0, 0.8 * -1.0), 1.1 * 3.0]
    assert float(out["loss_objective"]) == pytest.approx(-sum(terms) / 5) == pytest.approx(-0.48)
    assert float(out["clip_fraction"]) == pytest.approx(2 / 5)  # 1.5 and 0.7 lie outside [0.8, 1.2]
    kl = sum(r - 1 - math.log(r) for r in (1.5, 0.9, 1.0, 0.7, 1.1)) / 5
    assert float(out["kl"]) == pytest.approx(kl, rel=1e-5)
    # each agent's gradient is its own: d loss / d logp_i = -r_i A_i / n where r A is the minimum, 0 where
    # the clipped term is (1.5 with A > 0, 0.7 with A < 0) and for the absent agent
    lp.requires_grad_(True)
    clipped_surrogate(lp, old, adv, present, eps)["loss_objective"].backward()
    want = torch.tensor([[0.0, 0.9 * 2.0, -0.5], [0.0, -1.1 * 3.0, 0.0]]) / 5
    assert torch.allclose(lp.grad, want, atol=1e-6)


def test_advantages_are_normalised_over_the_present_agents_and_the_value_loss_is_theirs():
    adv = torch.tensor([[1.0, 2.0], [3.0, 100.0]])
    present = torch.tensor([[True, True], [True, False]])
    assert normalize_advantage(adv, present).tolist() == [[-1.0, 0.0], [1.0, 0.0]]  # mean 2, std 1
    shared = torch.tensor([[1.0], [3.0]])
    assert torch.allclose(normalize_advantage(shared), torch.tensor([[-1.0], [1.0]]) / math.sqrt(2))  # std sqrt(2)
    pred, target = torch.tensor([[1.0, 2.0], [0.0, 50.0]]), torch.tensor([[2.0, 2.0], [2.0, 0.0]])
    assert float(agent_value_loss(pred, target, present)) == pytest.approx(0.5 * (1.0 + 0.0 + 4.0) / 3)
    old = torch.tensor([[1.0, 2.0], [1.5, 0.0]])  # clip 0.2: step 1's agent 0 clipped to 1.5 - 0.2 = 1.3
    clipped = agent_value_loss(pred, target, present, old, clip=0.2)
    assert float(clipped) == pytest.approx(0.5 * (1.0 + 0.0 + max(4.0, (1.3 - 2.0) ** 2)) / 3)


def test_the_agent_critic_gives_one_value_per_token_in_the_log_probs_order():
    """CAV slots then lights, empty slots 0; the running statistics rescale the shared head so its
    outputs are preserved (PopArt), as the joint critic's."""
    set_composite_lp_aggregate(True).set()
    cfg = ModelConfig(dim=16, heads=2, ff_dim=16, hidden=16)
    torch.manual_seed(0)
    cav, tl = torch.rand(4, 3, 9), torch.rand(4, 2, 11)
    cav[..., -1] = torch.tensor([1.0, 0.0, 1.0])
    values = RecoveryAgentCritic(cfg)(cav, tl)
    assert values.shape == (4, 5) and bool((values[:, 1] == 0).all()) and bool((values[:, [0, 2, 3, 4]] != 0).all())
    actor, critic = build_modules(cfg, ("cav", "tl"), (-3.0, 3.0), init_spread=0.3, agent_values=True)
    from tensordict import TensorDict

    td = TensorDict({("cav", "observation"): cav, ("tl", "observation"): tl}, batch_size=[4])
    actor(td)
    critic(td)
    _, present = agent_log_probs(actor.get_dist(td), td)
    assert present.tolist() == [[1.0, 0.0, 1.0, 1.0, 1.0]] * 4 and td["agent_value"].shape == (4, 5)
    module = critic.module
    module.update_stats(torch.tensor([1.0, 3.0]), 1.0)  # the first batch sets the scale
    before = module(cav, tl)
    module.update_stats(torch.tensor([10.0, 30.0, 50.0]), 0.5)
    after, real = module(cav, tl), [0, 2, 3, 4]
    assert torch.allclose(after[:, real], before[:, real], atol=1e-4)
    assert bool((after[:, 1] == module.mean).all()), "an empty slot reads the running mean (masked by its users)"


def test_per_agent_needs_per_agent_ratios_and_no_team_spread():
    cfg = load_train_config("ppo-attn", overrides={"advantage": "per_agent", "ratio": "agent"})
    assert cfg.advantage == "per_agent" and load_train_config("ppo-attn").advantage == "joint"
    with pytest.raises(ConfigError, match='needs ratio = "agent"'):
        load_train_config("ppo", overrides={"advantage": "per_agent"})
    with pytest.raises(ConfigError, match="needs team_spread = 0"):
        load_train_config("ppo-attn", overrides={"advantage": "per_agent", "ratio": "agent"}, family="merge")
    with pytest.raises(ConfigError, match="advantage"):
        load_train_config("ppo", overrides={"advantage": "mine"})


# ---- training runs

TINY = {"frames": 300, "frames_per_batch": 150, "epochs": 2, "minibatch": 64, "eval_episodes": 1,
        "curve_every": 0, "checkpoint_every": 10, "model": {"dim": 16, "heads": 2, "ff_dim": 16, "hidden": 16}}
CASES = {  # name: algo, scenario, family defaults applied, overrides
    "merge_attn_team": ("ppo-attn", "merge_1", "merge", {}),  # the joint default with the merge's team spread
    "f8_ppo_agent_ratio": ("ppo", "figure_eight_1", None, {"ratio": "agent"}),  # per-agent ratios, shared advantage
}


def _fingerprint(name: str) -> dict:
    """A fixed-seed tiny training: its log.csv rows (all but fps) and its parameters' sha256."""
    import hashlib

    from agents.train import Trainer

    algo, scenario, family, extra = CASES[name]
    cfg = load_train_config(algo, overrides={**TINY, **extra}, family=family)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            trainer = Trainer(cfg, scenario, seed=5, out=Path(tmp), quiet=True)
            trainer.run()
            with open(Path(tmp) / "log.csv") as f:
                rows = [{k: v for k, v in r.items() if k != "fps"} for r in csv.DictReader(f)]
    finally:
        torch.set_num_threads(threads)
    h = hashlib.sha256()
    for part in (trainer.actor.state_dict(), trainer.critic.state_dict()):
        for k, v in part.items():
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return {"rows": rows, "sha256": h.hexdigest()}


@pytest.mark.parametrize("name", sorted(CASES))
def test_joint_advantage_trains_exactly_as_before_the_option(name):
    """The same log.csv as the code before ``advantage`` existed (tests/data/joint_reference.json; bit
    for bit on the machine that recorded it - there the sha256 of the parameters matched too; to float
    rounding elsewhere). The reference pins the env's dynamics as well: after a change meant to alter
    them (or the training defaults), record it again with ``python tests/test_advantages.py``."""
    want = json.loads((DATA / "joint_reference.json").read_text())[name]
    got = _fingerprint(name)
    assert len(got["rows"]) == len(want["rows"]) == 2
    for mine, ref in zip(got["rows"], want["rows"]):
        assert mine.keys() == ref.keys()
        for key, value in ref.items():
            a, b = float(mine[key]), float(value)
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-4, abs=1e-7), key


def test_a_tiny_per_agent_run_trains_exports_and_its_checkpoint_evaluates(tmp_path):
    """pz-train --config with ``advantage = "per_agent"`` on the merge (the family's defaults, no team
    spread): the critic has one value per agent, the policy is exported as ever and evaluates."""
    from agents.checkpoint import load_checkpoint
    from agents.evaluate import evaluate
    from agents.train import main

    cfg = tmp_path / "per_agent.toml"
    cfg.write_text('advantage = "per_agent"\nratio = "agent"\nteam_spread = 0.0\nframes_per_batch = 150\n'
                   "epochs = 2\nminibatch = 64\neval_episodes = 1\ncurve_every = 0\n"
                   "[model]\ndim = 16\nheads = 2\nff_dim = 16\nhidden = 16\n")
    out = tmp_path / "run"
    main(["--algo", "ppo-attn", "--scenario", "merge_1", "--frames", "300", "--seed", "1", "--out", str(out),
          "--config", str(cfg), "--quiet"])
    train = json.loads((out / "config.json").read_text())["train"]
    assert (train["advantage"], train["ratio"], train["hold"]) == ("per_agent", "agent", 5)
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert len(rows) == 2 and all(math.isfinite(float(r["loss_critic"])) and int(r["actor_updates"]) > 0
                                  for r in rows)
    state = load_checkpoint(out / "checkpoints" / "final.pt")
    assert state["critic"]["module.net.head.0.weight"].shape == (16, 32), "[token; pooled] -> hidden"
    assert (out / "policy.pt2").is_file() and (out / "eval.jsonl").is_file()
    records = evaluate(out / "checkpoints" / "final.pt", ["merge_1"], range(1))
    assert records[0]["algo"] == "ppo-attn" and records[0]["recovery_steps"] > 0


if __name__ == "__main__":  # re-record tests/data/joint_reference.json (see the test above)
    reference = json.loads((DATA / "joint_reference.json").read_text())
    reference.update({name: _fingerprint(name) for name in CASES})
    (DATA / "joint_reference.json").write_text(json.dumps(reference, indent=1))
    print({name: reference[name]["sha256"][:16] for name in CASES})
