"""The PPO update on the real env: starts at nominal, trains on the steps it should, stops on KL, and
the advantages GAE wrote are the ones the loss reads (on any device)."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tensordict.nn import set_composite_lp_aggregate  # noqa: E402

from agents.checkpoint import actor_from_checkpoint, load_checkpoint, model_config  # noqa: E402
from agents.config import load_train_config  # noqa: E402
from agents.evaluate import CheckpointPolicy, evaluate  # noqa: E402
from agents.models import ModelConfig, RecoveryActor  # noqa: E402
from agents.policy import (  # noqa: E402
    ExportablePolicy,
    actions_from_tensors,
    actor_network,
    build_modules,
    observations_to_tensors,
)
from agents.train import Trainer  # noqa: E402
from mixedautonomy_env.config import ConfigError  # noqa: E402

SMALL = {"frames": 600, "frames_per_batch": 600, "minibatch": 64, "epochs": 2, "eval_episodes": 1,
         "model": {"dim": 32, "heads": 2, "ff_dim": 32, "hidden": 32}}


def _trainer(tmp_path, algo="ppo", scenario="figure_eight_1", **overrides) -> Trainer:
    cfg = load_train_config(algo, overrides={**SMALL, **overrides})
    return Trainer(cfg, scenario, seed=3, out=tmp_path, quiet=True)


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """One 600-frame batch of whole figure_eight_1 episodes from the fresh (seed 3) ppo policy: it
    holds steps inside and outside recovery windows."""
    trainer = _trainer(tmp_path_factory.mktemp("collect"), episodes="full")
    collector = trainer.collector()
    data = next(iter(collector))
    collector.shutdown()
    under = data["next", "cav", "info", "under_control"][:, 0]
    assert 0 < int(under.sum()) < len(under)
    return data


def _obs(n_cav: int, n_tl: int, b: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(1)
    cav = torch.rand(b, n_cav, 9)
    cav[..., -1] = (torch.rand(b, n_cav) > 0.3).float()
    return cav, torch.rand(b, n_tl, 11)


@pytest.mark.parametrize("attention", [True, False])
@pytest.mark.parametrize("light_actions", [3, 2])
def test_fresh_policy_deterministic_actions_are_exactly_nominal(attention, light_actions):
    set_composite_lp_aggregate(True).set()  # as the trainer does (one joint log-probability)
    actor, _ = build_modules(ModelConfig(attention=attention, light_actions=light_actions), ("cav", "tl"),
                             (-3.0, 3.0), init_spread=0.3, init_follow=0.8)
    net = actor_network(actor)
    policy = ExportablePolicy(net, -3.0, 3.0)
    accel, lights = policy(*_obs(7, 9))
    assert accel.shape == (5, 7) and bool((accel == 0.0).all()), "residual exactly 0.0, not 1e-8"
    assert bool((lights == 0).all()), "FOLLOW (or keep)"
    obs = {f"cav_{i}": np.random.rand(9).astype(np.float32) for i in range(3)}
    obs.update({f"tl_{i}": np.random.rand(11).astype(np.float32) for i in range(2)})
    acts = actions_from_tensors(*policy(*observations_to_tensors(obs, 3, 2)), 3, 2)
    assert all(acts[f"cav_{i}"].dtype == np.float32 and acts[f"cav_{i}"][0] == 0.0 for i in range(3))
    assert [acts["tl_0"], acts["tl_1"]] == [0, 0]
    loc, scale, logits = net(*_obs(7, 9))
    assert torch.allclose(scale, torch.full_like(scale, 0.1)), "0.3 m/s^2 spread on a +-3 range"
    probs = logits.softmax(-1)
    assert torch.allclose(probs[..., 0], torch.full_like(probs[..., 0], 0.8), atol=1e-6)


@pytest.mark.parametrize(("scenario", "algo"), [("figure_eight_1", "ppo-attn"), ("grid_0", "ppo")])
def test_fresh_policy_drives_exactly_like_no_recovery(tmp_path, scenario, algo):
    trainer = _trainer(tmp_path, algo, scenario)
    ckpt = tmp_path / "fresh.pt"
    trainer.save(ckpt)
    mine = evaluate(ckpt, [scenario], range(1001, 1003))
    none = evaluate(None, [scenario], range(1001, 1003))
    assert all(a["recovery_steps"] > 0 for a in mine), "a window opened and the policy was asked to act"
    for a, b in zip(mine, none):
        for key in set(a) - {"algo", "checkpoint", "recovery_steps"}:  # steps the policy drove: 0 for none
            x, y = a[key], b[key]
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), key
    exported = tmp_path / "fresh.pt2"
    from agents.export import export_policy

    program = torch.export.load(export_policy(ckpt, exported)).module()
    accel, lights = program(*_obs(6, 4))
    assert bool((accel == 0.0).all()) and bool((lights == 0).all())


class _CudaLike:
    """A collected batch whose ``.to`` returns a copy, as moving it to a CUDA device does."""

    def __init__(self, data) -> None:
        self.data = data

    def to(self, device):
        return self.data.clone()


def _record_losses(trainer):
    """Wrap the actor's loss and the critic's: the steps each is given."""
    seen = {"actor": [], "critic": []}
    actor_loss, critic_loss = trainer.loss.forward, trainer.critic_loss

    def actor(td):
        seen["actor"].append(td.clone())
        return actor_loss(td)

    def critic(td):
        seen["critic"].append(td.clone())
        return critic_loss(td)

    trainer.loss.forward, trainer.critic_loss = actor, critic
    return seen


def test_the_loss_reads_the_advantages_gae_wrote_on_any_device(tmp_path, batch):
    trainer = _trainer(tmp_path, kl_target=0.0)
    reference = trainer.recovery_batch(batch.clone())  # GAE with the critic before any update
    moved = trainer.recovery_batch(_CudaLike(batch.clone()))
    assert torch.equal(moved.actor["advantage"], reference.actor["advantage"]), "GAE wrote into the moved copy"
    seen = _record_losses(trainer)
    trainer.update(_CudaLike(batch.clone()))
    per_epoch = len(seen["actor"]) // trainer.cfg.epochs
    read = torch.cat([td["advantage"] for td in seen["actor"][:per_epoch]]).reshape(-1).sort().values
    assert torch.allclose(read, reference.actor["advantage"].reshape(-1).sort().values)
    targets = torch.cat([td["value_target"] for td in seen["critic"][:len(seen["critic"]) // 2]]).reshape(-1)
    targets = targets.sort().values
    assert torch.allclose(targets, reference.critic["value_target"].reshape(-1).sort().values)
    # the loss has no critic: it cannot recompute advantages per minibatch, a missing one is an error
    assert trainer.loss.critic_network is None
    with pytest.raises(RuntimeError, match="cannot compute advantage"):
        trainer.loss(reference.actor[:8].exclude("advantage"))


def test_actor_trains_on_controlled_steps_and_critic_on_every_step(tmp_path, batch):
    trainer = _trainer(tmp_path, kl_target=0.0)
    seen = _record_losses(trainer)
    stats = trainer.update(batch.clone())
    under = batch["next", "cav", "info", "under_control"][:, 0]
    n_ctrl, n_all, epochs = int(under.sum()), len(under), trainer.cfg.epochs
    actor_flags = torch.cat([td["next", "cav", "info", "under_control"][:, 0] for td in seen["actor"]])
    critic_flags = torch.cat([td["next", "cav", "info", "under_control"][:, 0] for td in seen["critic"]])
    assert bool(actor_flags.all()) and len(actor_flags) == epochs * n_ctrl
    assert len(critic_flags) == epochs * n_all and int(critic_flags.sum()) == epochs * n_ctrl
    assert max(td.batch_size.numel() for td in seen["actor"] + seen["critic"]) <= trainer.cfg.minibatch
    assert stats["actor_steps"] == n_ctrl and stats["critic_steps"] == n_all
    assert stats["control"] == pytest.approx(n_ctrl / n_all)
    assert stats["actor_updates"] == len(seen["actor"]) and stats["kl_stop_epoch"] == 0
    for key in ("kl", "clip_fraction", "entropy_cav", "explained_variance", "grad_norm_actor", "grad_norm_critic"):
        assert math.isfinite(stats[key]), key
    assert math.isnan(stats["entropy_tl"]), "no lights on the figure eight"
    # off: the actor trains on every step too
    trainer = _trainer(tmp_path, kl_target=0.0, recovery_steps_only=False)
    seen = _record_losses(trainer)
    trainer.update(batch.clone())
    assert sum(td.batch_size.numel() for td in seen["actor"]) == epochs * n_all


def test_kl_early_stopping_stops_the_actor_and_lowers_its_rate(tmp_path, batch):
    trainer = _trainer(tmp_path, kl_target=1e-6, minibatch=16, epochs=3)  # above float32 rounding (~1e-7)
    lr = trainer.optim.param_groups[0]["lr"]
    seen = _record_losses(trainer)
    stats = trainer.update(batch.clone())
    # the first step starts at the collecting policy (KL ~ 0, float32 rounding); the next minibatch sees
    # KL > 1e-6
    assert stats["actor_updates"] == 1 and stats["kl_stop_epoch"] == 1 and len(seen["actor"]) == 2
    n_all = batch.batch_size.numel()
    assert sum(td.batch_size.numel() for td in seen["critic"]) == 3 * n_all, "the critic keeps its epochs"
    assert stats["lr"] == pytest.approx(lr / 1.5)
    free = _trainer(tmp_path, kl_target=0.0, minibatch=16, epochs=3)
    n_ctrl = int(batch["next", "cav", "info", "under_control"][:, 0].sum())
    assert free.update(batch.clone())["actor_updates"] == 3 * -(-n_ctrl // 16)


def test_discounts_follow_the_step_length_and_overrides_win(tmp_path):
    fig = _trainer(tmp_path).cfg
    assert fig.gamma == pytest.approx(0.995) and fig.gamma * fig.lmbda == pytest.approx(0.99)
    grid = _trainer(tmp_path, "ppo", "grid_0").cfg
    assert grid.gamma == pytest.approx(0.975) and grid.gamma * grid.lmbda == pytest.approx(0.95)
    assert grid.model.light_actions == 3
    fixed = _trainer(tmp_path, gamma=0.9, lmbda=0.5).cfg
    assert (fixed.gamma, fixed.lmbda) == (0.9, 0.5)
    with pytest.raises(ConfigError, match="kl_target must be >= 0"):
        load_train_config("ppo", overrides={"kl_target": -1.0})
    with pytest.raises(ConfigError, match="unknown config key 'entropy_coeff'"):
        load_train_config("ppo", overrides={"entropy_coeff": 0.01})


def test_old_checkpoints_without_new_model_fields_still_load(tmp_path):
    trainer = _trainer(tmp_path, "ppo", "grid_0")
    ckpt = tmp_path / "new.pt"
    trainer.save(ckpt)
    state = load_checkpoint(ckpt)
    old = dict(state, model={k: v for k, v in state["model"].items() if k != "light_actions"})
    old["model"]["a_future_field"] = 1
    assert model_config(old["model"], None).light_actions == 3
    net = actor_from_checkpoint(old)
    assert isinstance(net, RecoveryActor) and net.tl_head[-1].out_features == 3
    two = RecoveryActor(ModelConfig(light_actions=2, **{k: state["model"][k] for k in ("dim", "heads", "ff_dim",
                                                                                       "hidden", "attention")}))
    prefix = "module.0.module.net."
    legacy = dict(old, actor={prefix + k: v for k, v in two.state_dict().items()})
    assert actor_from_checkpoint(legacy).tl_head[-1].out_features == 2, "read from the head's weights"
    CheckpointPolicy(legacy)  # evaluates


def test_agent_ratio_recomputes_the_collecting_per_agent_log_probs(tmp_path, batch):
    """``ratio = "agent"`` needs each agent's log-probability under the collecting policy; the collector
    stored only their sum. Recomputed before the update, they must add up to it exactly, and at the
    collecting policy the loss is the mean normalised advantage over present agents, KL 0, nothing clipped."""
    trainer = _trainer(tmp_path, ratio="agent", kl_target=0.0)
    steps = trainer.recovery_batch(batch.clone()).actor
    old = trainer.old_agent_log_probs(steps)
    present = steps["cav", "observation"][..., -1] > 0.5
    assert old.shape == present.shape and bool((old[~present] == 0).all())
    assert torch.allclose(old.sum(-1), steps["sample_log_prob"].reshape(-1), atol=1e-4)
    out = trainer.agent_ratio_loss(steps, old)
    adv = steps["advantage"].reshape(-1)
    adv = (adv - adv.mean()) / adv.std()
    weight = present.sum(-1).to(adv.dtype)
    assert float(out["loss_objective"]) == pytest.approx(float(-(adv * weight).sum() / weight.sum()), abs=1e-5)
    assert float(out["kl"]) == pytest.approx(0.0, abs=1e-6) and float(out["clip_fraction"]) == 0.0


def test_agent_ratio_update_moves_the_policy_within_its_per_agent_kl(tmp_path, batch):
    trainer = _trainer(tmp_path, ratio="agent", kl_target=0.0)
    before = [p.detach().clone() for p in trainer.actor.parameters()]
    stats = trainer.update(batch.clone())
    n_ctrl = int(batch["next", "cav", "info", "under_control"][:, 0].sum())
    assert stats["actor_updates"] == trainer.cfg.epochs * -(-n_ctrl // trainer.cfg.minibatch)
    assert any(not torch.equal(a, b) for a, b in zip(before, trainer.actor.parameters()))
    assert 0 < stats["kl"] < 1 and math.isfinite(stats["clip_fraction"])
    stopped = _trainer(tmp_path, ratio="agent", kl_target=1e-9, minibatch=16, epochs=3).update(batch.clone())
    assert stopped["actor_updates"] == 1 and stopped["kl_stop_epoch"] == 1
