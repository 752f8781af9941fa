"""pz-train --resume: a stopped run continues from its last checkpoint instead of starting again."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from agents.checkpoint import load_checkpoint  # noqa: E402
from agents.config import load_train_config  # noqa: E402
from agents.train import Trainer, main  # noqa: E402
from mixedautonomy_env.config import ConfigError  # noqa: E402

CONFIG = ("frames_per_batch = 300\nepochs = 1\nminibatch = 64\ncheckpoint_every = 1\neval_episodes = 1\n"
          "[model]\ndim = 16\nheads = 2\nff_dim = 16\nhidden = 16\n")


class _StopError(Exception):
    pass


class _StopsAtBatch3(Trainer):
    """A run killed while it collects its third batch (after two checkpoints)."""

    def update(self, data):
        if self.frames > 600:
            raise _StopError
        return super().update(data)


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "log.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_a_stopped_run_resumes_from_its_last_checkpoint(tmp_path):
    """Two batches done, killed in the third: --resume loads the checkpoint (frames, weights, the
    adapted learning rate), keeps the two log rows, trains only the third batch and finishes; a
    finished run resumes to nothing; another config or seed is refused."""
    path = tmp_path / "c.toml"
    path.write_text(CONFIG)
    cfg = load_train_config("ppo", path, {"frames": 900})
    out = tmp_path / "run"
    with pytest.raises(_StopError):
        _StopsAtBatch3(cfg, "figure_eight_1", 4, out, quiet=True).run()
    before = _rows(out)
    assert [r["batch"] for r in before] == ["1", "2"] and not (out / "checkpoints" / "final.pt").exists()
    lr = load_checkpoint(out / "checkpoints" / "last.pt")["optimizer"]["param_groups"][0]["lr"]

    trainer = Trainer(cfg, "figure_eight_1", 4, out, quiet=True)
    assert trainer.resume() == 2 and trainer.frames == 600
    assert trainer.optim.param_groups[0]["lr"] == lr
    final = Trainer(cfg, "figure_eight_1", 4, out, quiet=True).run(resume=True)
    after = _rows(out)
    assert [r["batch"] for r in after] == ["1", "2", "3"] and after[:2] == before
    assert load_checkpoint(final)["frames"] == 900
    stamp = final.stat().st_mtime_ns
    assert Trainer(cfg, "figure_eight_1", 4, out, quiet=True).run(resume=True) == final
    assert final.stat().st_mtime_ns == stamp

    other = load_train_config("ppo", path, {"frames": 900, "epochs": 2})
    with pytest.raises(ConfigError, match="other settings.*epochs"):
        Trainer(other, "figure_eight_1", 4, out, quiet=True).resume()
    with pytest.raises(ConfigError, match="seed differs"):
        Trainer(cfg, "figure_eight_1", 5, out, quiet=True).resume()


def test_resume_needs_a_run_folder(capsys):
    with pytest.raises(SystemExit):
        main(["--algo", "ppo", "--scenario", "figure_eight_1", "--resume"])
    assert "--resume needs --out" in capsys.readouterr().err


def test_resume_of_an_empty_folder_starts_the_run(tmp_path):
    """--resume where nothing was trained yet is a plain run (the study passes it every time)."""
    path = tmp_path / "c.toml"
    path.write_text(CONFIG)
    main(["--algo", "ppo", "--scenario", "figure_eight_1", "--frames", "300", "--seed", "1", "--out",
          str(tmp_path / "run"), "--config", str(path), "--quiet", "--resume"])
    assert json.loads((tmp_path / "run" / "config.json").read_text())["seed"] == 1
    assert [r["batch"] for r in _rows(tmp_path / "run")] == ["1"]
