"""The imitation start (agents.imitation) on the real bottleneck: the expert's recorded decisions are
its own, the fit makes the actor play them, and pz-train's trainer runs it before the first batch."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.config import load_train_config  # noqa: E402
from agents.imitation import imitate, imitation_loss, record_expert  # noqa: E402
from agents.models import RecoveryActor  # noqa: E402
from agents.train import Trainer, training_overrides  # noqa: E402
from mixedautonomy_env.config import ConfigError  # noqa: E402
from mixedautonomy_env.experts import make_expert  # noqa: E402
from mixedautonomy_env.lights import FOLLOW  # noqa: E402

SMALL = {"frames": 600, "frames_per_batch": 600, "minibatch": 64, "epochs": 1, "eval_episodes": 1,
         "model": {"dim": 32, "heads": 2, "ff_dim": 32, "hidden": 32}}


@pytest.fixture(scope="module")
def demos():
    cfg = load_train_config("ppo-attn", family="bottleneck")
    return record_expert("bottleneck_1", training_overrides(cfg), [100_000, 100_001])


def test_recorded_decisions_are_the_experts_own(demos):
    """Every recorded step is the (stateless) expert's action on the recorded observation, in the
    env's agent order, and the meter was used (closed or held), so there is something to learn."""
    expert = make_expert("bottleneck", max_accel=3.0, max_decel=3.0)  # the family's action bounds
    n_cav, n_tl = demos.cav.shape[1], demos.tl.shape[1]
    assert len(demos) > 100 and n_tl == 1 and demos.episodes == 2
    for k in range(0, len(demos), 37):
        obs = {f"cav_{i}": demos.cav[k, i].numpy() for i in range(n_cav)}
        obs.update({f"tl_{i}": demos.tl[k, i].numpy() for i in range(n_tl)})
        act = expert(obs)
        assert [act[f"tl_{i}"] for i in range(n_tl)] == demos.light[k].tolist()
        np.testing.assert_array_equal([act[f"cav_{i}"][0] for i in range(n_cav)], demos.accel[k].numpy())
    assert (demos.light != FOLLOW).any()


def test_the_fit_makes_the_actor_play_the_expert_and_keeps_its_spread(demos):
    torch.manual_seed(0)
    net = RecoveryActor(load_train_config("ppo-attn", overrides=SMALL).model)
    net.init_nominal(scale=0.1, follow=0.8)  # the trainer's start: residual 0 with a 0.3 m/s^2 spread
    with torch.no_grad():
        _, before = imitation_loss(net, demos.cav, demos.tl, demos.accel, demos.light, reach=3.0)
        scale = net(demos.cav, demos.tl)[1]
    fit = imitate(net, demos, reach=3.0, epochs=40, lr=3e-3, minibatch=128)
    assert before["light_accuracy"] == pytest.approx(float((demos.light == FOLLOW).float().mean()))  # nominal
    assert fit["light_accuracy"] > 0.95 > before["light_accuracy"]
    assert fit["cav_rmse"] < before["cav_rmse"]
    with torch.no_grad():
        torch.testing.assert_close(net(demos.cav, demos.tl)[1], scale)  # PPO explores as widely as from nominal


def test_the_trainer_fits_the_actor_before_its_first_batch(tmp_path):
    cfg = load_train_config("ppo-attn", family="bottleneck", overrides={**SMALL, "imitation_episodes": 1})
    trainer = Trainer(cfg, "bottleneck_1", seed=3, out=tmp_path, quiet=True)
    tmp_path.mkdir(exist_ok=True)
    stats = trainer.imitation_start()
    saved = json.loads((tmp_path / "imitation.json").read_text())
    assert saved["seeds"] == [103_000, 103_000] and saved["episodes"] == 1  # the run's first training seed
    assert saved["light_accuracy"] == stats["light_accuracy"] > 0.8


@pytest.mark.parametrize("bad", [{"imitation_episodes": -1}, {"imitation_epochs": 0}, {"imitation_lr": 0.0}])
def test_bad_imitation_settings_are_refused(bad):
    with pytest.raises(ConfigError, match="imitation"):
        load_train_config("ppo", overrides=bad)


def test_a_held_policy_imitates_one_decision_per_hold():
    """With ``hold`` (the merge's default decision interval) the expert decides once per held
    decision, as training asks the policy: about a fifth as many decisions as at every step."""
    cfg = load_train_config("ppo-attn", family="merge")
    every = record_expert("merge_1", training_overrides(cfg), [100_000], hold=1)
    held = record_expert("merge_1", training_overrides(cfg), [100_000], hold=cfg.hold)
    assert cfg.hold == 5 and len(every) / 6 < len(held) < len(every) / 4


def test_no_recovery_window_to_imitate_is_a_clear_error():
    with pytest.raises(ConfigError, match="no recovery window"):
        record_expert("figure_eight_1", {"faults": []}, [100_000])
