"""pz-train / pz-eval / pz-export end to end on the real env, the models, and bad input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from agents.config import load_train_config  # noqa: E402
from agents.evaluate import CheckpointPolicy, evaluate  # noqa: E402
from agents.models import Encoder, ModelConfig, RecoveryActor  # noqa: E402
from agents.train import Trainer, main, resolve_device  # noqa: E402
from mixedautonomy_env.config import ConfigError  # noqa: E402

TINY = """
frames_per_batch = 300
epochs = 2
minibatch = 64
checkpoint_every = 1
eval_episodes = 1
[model]
dim = 32
heads = 2
ff_dim = 32
hidden = 32
"""


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module", params=["ppo-attn", "ppo"])
def trained(request, tmp_path_factory, tiny_config) -> Path:
    """A tiny pz-train run of each algo on figure_eight_1; returns its run folder."""
    out = tmp_path_factory.mktemp(request.param)
    main(["--algo", request.param, "--scenario", "figure_eight_1", "--frames", "900", "--seed", "1",
          "--out", str(out), "--config", str(tiny_config), "--quiet"])
    return out


def test_run_folder_holds_config_log_checkpoints_policy_and_eval(trained):
    config = json.loads((trained / "config.json").read_text())
    assert config["scenario"]["id"] == "figure_eight_1" and config["train"]["frames"] == 900
    rows = (trained / "log.csv").read_text().splitlines()
    assert rows[0].startswith("batch,frames,fps") and len(rows) == 1 + 3
    for name in ("checkpoints/final.pt", "checkpoints/last.pt", "policy.pt2", "eval.jsonl", "curves.png"):
        assert (trained / name).is_file(), name
    record = json.loads((trained / "eval.jsonl").read_text().splitlines()[0])
    assert record["scenario"] == "figure_eight_1" and "ttr_s" in record and "crashes" in record


def test_checkpoint_evaluates_on_other_variants_of_its_family(trained):
    ckpt = trained / "checkpoints" / "final.pt"
    ticks: list[int] = []
    records = evaluate(ckpt, ["figure_eight_unseen", "figure_eight_2"], range(2), noise=0.01, progress=ticks.append)
    assert ticks == [1, 1, 1, 1], "pz-eval's bar moves as episodes finish, not once at the end"
    assert [(r["scenario"], r["seed"]) for r in records] == [
        ("figure_eight_unseen", 0), ("figure_eight_unseen", 1), ("figure_eight_2", 0), ("figure_eight_2", 1)]
    assert all(r["algo"] == load_checkpoint(ckpt)["algo"] for r in records)
    with pytest.raises(CheckpointError, match="figure_eight family.*cannot drive merge_0"):
        evaluate(ckpt, ["merge_0"], range(1))
    other = "ppo" if load_checkpoint(ckpt)["algo"] == "ppo-attn" else "ppo-attn"
    with pytest.raises(CheckpointError, match=f"trained with --algo .*, not {other}"):
        evaluate(ckpt, ["figure_eight_1"], range(1), algo=other)


def test_exported_policy_runs_without_our_code_and_matches(trained):
    policy_file = trained / "policy.pt2"
    code = (
        "import sys, json, torch\n"
        f"p = torch.export.load({str(policy_file)!r}).module()\n"
        "torch.manual_seed(0)\n"
        "cav = torch.rand(3, 7, 9); cav[..., -1] = 1.0; cav[0, 5:, -1] = 0.0\n"
        "a, s = p(cav, torch.zeros(3, 2, 11))\n"
        "b, _ = p(torch.rand(1, 30, 9), torch.zeros(1, 2, 11))\n"
        "assert not any(m.startswith(('agents', 'mixedautonomy')) for m in sys.modules)\n"
        "print(json.dumps({'a': a.tolist(), 'shape': list(b.shape)}))\n"
    )
    out = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                    check=True, cwd="/").stdout)
    assert out["shape"] == [1, 30]
    torch.manual_seed(0)
    cav = torch.rand(3, 7, 9)
    cav[..., -1] = 1.0
    cav[0, 5:, -1] = 0.0
    mine = CheckpointPolicy(load_checkpoint(trained / "checkpoints" / "final.pt")).module(cav, torch.zeros(3, 2, 11))
    assert np.allclose(out["a"], mine[0].detach().numpy(), atol=1e-5)
    assert np.all(np.array(out["a"])[0, 5:] == 0.0), "empty slots get no acceleration"


def test_training_is_reproducible(tmp_path, tiny_config):
    cfg = load_train_config("ppo-attn", tiny_config, {"frames": 300, "epochs": 1})
    weights = []
    for run in ("a", "b"):
        trainer = Trainer(cfg, "merge_0", seed=7, out=tmp_path / run, quiet=True)
        trainer.run()
        weights.append(trainer.actor.state_dict())
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_updates_use_only_steps_under_recovery_control(tmp_path, tiny_config):
    # whole episodes: the steps before the first window are outside it (a 600-frame batch of window
    # episodes is all inside the figure eight's 40-s stall window)
    cfg = load_train_config("ppo", tiny_config, {"frames": 600, "frames_per_batch": 600, "episodes": "full"})
    trainer = Trainer(cfg, "figure_eight_1", seed=3, out=tmp_path, quiet=True)
    collector = trainer.collector()
    data = next(iter(collector))
    collector.shutdown()
    under = data["next", "cav", "info", "under_control"][:, 0]
    batch = trainer.recovery_batch(data)
    assert 0 < under.sum() < len(under), "the batch has steps inside and outside recovery windows"
    assert batch.actor.batch_size.numel() == int(under.sum())
    assert batch.control == pytest.approx(float(under.float().mean()))
    assert bool(batch.actor["next", "cav", "info", "under_control"].all())
    assert batch.critic.batch_size.numel() == len(under), "the critic gets every step"
    assert torch.isfinite(batch.actor["advantage"]).all() and torch.isfinite(batch.critic["value_target"]).all()


def test_masked_attention_gives_no_nan_with_all_slots_empty():
    for attention in (True, False):
        actor = RecoveryActor(ModelConfig(attention=attention))
        empty = torch.zeros(4, 6, 9, requires_grad=True)  # present flag 0 everywhere
        loc, scale, logits = actor(empty, torch.zeros(4, 0, 11))
        assert torch.isfinite(loc).all() and torch.isfinite(scale).all() and logits.shape == (4, 0, 3)
        (loc.sum() + scale.sum()).backward()
        assert all(torch.isfinite(p.grad).all() for p in actor.parameters() if p.grad is not None)


def test_one_network_runs_on_any_number_of_agents():
    enc = Encoder(ModelConfig())
    for n_cav, n_tl in ((1, 0), (14, 0), (0, 25), (5, 9)):
        cav = torch.rand(2, n_cav, 9)
        cav[..., -1] = 1.0
        c, t, pooled = enc(cav, torch.rand(2, n_tl, 11))
        assert c.shape == (2, n_cav, 64) and t.shape == (2, n_tl, 64) and pooled.shape == (2, 64)


def test_attention_lets_agents_see_each_other_and_the_baseline_does_not():
    torch.manual_seed(0)
    cav = torch.rand(1, 4, 9)
    cav[..., -1] = 1.0
    changed = cav.clone()
    changed[0, 3, :8] += 0.5  # only agent 3 changes
    for attention, coupled in ((True, True), (False, False)):
        actor = RecoveryActor(ModelConfig(attention=attention))
        a, b = actor(cav, torch.zeros(1, 0, 11))[0], actor(changed, torch.zeros(1, 0, 11))[0]
        assert (not torch.allclose(a[0, 0], b[0, 0])) == coupled


def test_bad_input_is_a_clear_error(tmp_path, capsys, tiny_config, trained):
    with pytest.raises(SystemExit) as err:
        main(["--algo", "dqn", "--scenario", "merge_0"])
    assert err.value.code == 2 and "invalid choice: 'dqn'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        main(["--algo", "ppo", "--scenario", "merge_9", "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and "unknown scenario 'merge_9'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        main(["--algo", "ppo", "--scenario", "merge_0", "--frames", "0"])
    assert err.value.code == 2 and "--frames must be a positive" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("learning_rate = 0.1\n")
    with pytest.raises(SystemExit) as err:
        main(["--algo", "ppo", "--scenario", "merge_0", "--config", str(bad)])
    assert err.value.code == 2 and "unknown config key 'learning_rate'" in capsys.readouterr().err
    held = tmp_path / "held"  # an earlier run's folder: without --resume nothing in it is touched
    held.mkdir()
    (held / "log.csv").write_text("batch,frames\n1,10\n")
    with pytest.raises(SystemExit) as err:
        main(["--algo", "ppo", "--scenario", "merge_0", "--out", str(held), "--frames", "10"])
    assert err.value.code == 2 and "already holds a run (log.csv); pass --resume" in capsys.readouterr().err
    assert (held / "log.csv").read_text() == "batch,frames\n1,10\n" and sorted(held.iterdir()) == [held / "log.csv"]
    with pytest.raises(SystemExit) as err:
        main(["--algo", "ppo", "--scenario", "merge_0", "--out", str(held), "--resume", "--overwrite"])
    assert err.value.code == 2 and "give one of them" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="config for 'ppo-attn', not 'ppo'"):
        load_train_config("ppo", _write(tmp_path / "a.toml", 'algo = "ppo-attn"\n'))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(_write(tmp_path / "junk.pt", "junk"))
    from agents.evaluate import main as eval_main
    with pytest.raises(SystemExit) as err:
        eval_main([str(trained / "checkpoints" / "final.pt"), "--scenario", "grid_0", "--out", str(tmp_path / "e")])
    assert err.value.code == 2 and "cannot drive grid_0" in capsys.readouterr().err


def test_overwrite_replaces_the_run_and_keeps_other_files(tmp_path):
    held = tmp_path / "held"
    (held / "checkpoints").mkdir(parents=True)
    (held / "log.csv").write_text("batch,frames\n1,10\n7,70\n")
    (held / "notes.txt").write_text("mine")
    cfg = _write(tmp_path / "c.toml", "eval_episodes = 1\nframes_per_batch = 10\n")
    main(["--algo", "ppo", "--scenario", "merge_0", "--out", str(held), "--frames", "10", "--overwrite", "--quiet",
          "--config", str(cfg), "--no-family-defaults"])
    rows = (held / "log.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].split(",")[0] == "1", rows  # a fresh one-batch log, not the old one's
    assert (held / "notes.txt").read_text() == "mine" and (held / "checkpoints" / "final.pt").is_file()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_cuda_falls_back_to_the_cpu_when_absent():
    device = resolve_device("cuda")
    assert device.type == ("cuda" if torch.cuda.is_available() else "cpu")


def test_a_crash_mid_training_leaves_the_last_checkpoint_usable(tmp_path, tiny_config):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "agents.train", "--algo", "ppo", "--scenario", "figure_eight_1",
                             "--frames", "100000", "--out", str(out), "--config", str(tiny_config), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = out / "checkpoints" / "last.pt"
    deadline = time.time() + 240
    while not last.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert last.exists(), "a checkpoint was written before the crash"
    state = load_checkpoint(last)
    assert state["frames"] >= 300
    records = evaluate(last, ["figure_eight_1"], range(1))
    assert records[0]["algo"] == "ppo"


@pytest.mark.slow
def test_several_worker_processes(tmp_path, tiny_config):
    cfg = load_train_config("ppo", tiny_config, {"frames": 600, "frames_per_batch": 600})
    trainer = Trainer(cfg, "figure_eight_1", seed=0, out=tmp_path, workers=2, quiet=True)
    trainer.run()
    assert trainer.frames >= 600 and len((tmp_path / "log.csv").read_text().splitlines()) == 2


def test_training_crash_weight_changes_the_training_reward_only(tmp_path, tiny_config):
    """``crash_weight`` in a train config replaces the family's crash weight in training episodes; the
    default keeps it; the evaluation protocol never sees it; a negative one is a clear error."""
    import mixedautonomy_env as ma
    from agents.train import training_overrides
    from mixedautonomy_env.protocol import PAPER_NOISE, evaluation_overrides

    family = ma.load_scenario("figure_eight_1").reward.crash_weight
    assert "reward" not in training_overrides(load_train_config("ppo", tiny_config))
    cfg = load_train_config("ppo", tiny_config, {"crash_weight": 1.0})
    env = ma.parallel_env("figure_eight_1", **training_overrides(cfg))
    assert env.config.reward.crash_weight == 1.0 != family
    env.close()
    assert "reward" not in evaluation_overrides("figure_eight_1", PAPER_NOISE)
    with pytest.raises(ConfigError, match="crash_weight must be >= 0"):
        load_train_config("ppo", tiny_config, {"crash_weight": -1.0})


def test_a_plain_pz_train_uses_its_familys_defaults(tmp_path):
    """``pz-train --scenario S`` layers S's family's configs/train/families/<family>.toml over the
    algo's defaults; --config and --frames override it, --no-family-defaults drops it."""
    from agents.config import family_defaults
    from agents.train import parse_args, train_config_of

    plain = train_config_of(parse_args(["--algo", "ppo-attn", "--scenario", "figure_eight_unseen"]))
    want = family_defaults("figure_eight")
    assert want["hold"] > 1 and want["team_spread"] > 0  # what the probes found to learn there
    assert (plain.hold, plain.team_spread, plain.frames, plain.crash_weight) == (
        want["hold"], want["team_spread"], want["frames"], want["crash_weight"])
    assert plain.horizon_s.figure_eight == want["horizon_s"]["figure_eight"] and plain.horizon_s.grid == 40.0
    own = _write(tmp_path / "own.toml", "hold = 2\n")
    mine = train_config_of(parse_args(["--algo", "ppo", "--scenario", "figure_eight_1", "--config", str(own),
                                       "--frames", "99"]))
    assert (mine.hold, mine.frames, mine.team_spread) == (2, 99, want["team_spread"])
    bare = train_config_of(parse_args(["--algo", "ppo", "--scenario", "figure_eight_1", "--no-family-defaults"]))
    assert (bare.hold, bare.team_spread, bare.crash_weight) == (1, 0.0, None)
    merge = train_config_of(parse_args(["--algo", "ppo", "--scenario", "merge_unseen"]))
    assert merge.hold == family_defaults("merge")["hold"] and merge.horizon_s.figure_eight == 20.0
    neck = train_config_of(parse_args(["--algo", "ppo-attn", "--scenario", "bottleneck_unseen"]))
    assert neck.imitation_episodes == family_defaults("bottleneck")["imitation_episodes"] > 0  # the meter's start
    assert bare.imitation_episodes == 0


def test_a_held_policy_trains_evaluates_and_exports_with_its_hold(tmp_path, tiny_config):
    """``hold = 3``: gamma follows the 0.3-s decision, and the checkpoint, its policy and the
    exported program all carry the hold, so pz-eval acts the way the policy was trained."""
    from agents.evaluate import load_policy_source
    from agents.export import export_policy

    cfg = tmp_path / "hold.toml"
    cfg.write_text("hold = 3\n" + tiny_config.read_text())
    main(["--algo", "ppo", "--scenario", "figure_eight_1", "--frames", "300", "--seed", "2",
          "--out", str(tmp_path / "run"), "--config", str(cfg), "--quiet"])
    train = json.loads((tmp_path / "run" / "config.json").read_text())["train"]
    assert train["hold"] == 3 and train["gamma"] == pytest.approx(1 - 0.3 / 5.0)  # the family's 5-s horizon
    final = tmp_path / "run" / "checkpoints" / "final.pt"
    assert CheckpointPolicy(load_policy_source(final)).hold == 3
    program = export_policy(final, tmp_path / "p.pt2")
    assert load_policy_source(program)["hold"] == 3 and CheckpointPolicy(load_policy_source(program)).hold == 3
    with pytest.raises(ConfigError, match="hold must be > 0"):
        load_train_config("ppo", tiny_config, {"hold": 0})
