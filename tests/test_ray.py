"""Scale-out on Ray (issue 13): a local 2-CPU Ray cluster started inside the tests gives the same
numbers as the local paths - pz-eval's records, leaderboard scoring, pz-train's weights - and tasks
that die or hang are retried once and then reported. Skipped where Ray is not installed (it is an
optional extra: ``mixedautonomy[ray]``; the README's test install includes it)."""

from __future__ import annotations

import json
import os
import sqlite3
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from leaderboard import scoring  # noqa: E402
from mixedautonomy_env import scaleout  # noqa: E402
from mixedautonomy_env.scaleout import ScaleOutError, run_tasks  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from test_leaderboard import HEURISTIC, SUITE, python_submission  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster of 2 CPUs for this module; `--ray auto` in the code under test joins it."""
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the tasks below travel by value
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield "auto"
    ray.shutdown()


def test_unreachable_address_is_a_clear_error_within_seconds():
    start = time.monotonic()
    with pytest.raises(ScaleOutError, match="127.0.0.1:1"):
        scaleout.connect("127.0.0.1:1", timeout_s=2)
    with pytest.raises(ScaleOutError, match="HOST:PORT"):
        scaleout.connect("no-port-here")
    assert time.monotonic() - start < 10


def test_unreachable_address_stops_the_commands_before_any_work(tmp_path, capsys):
    from agents.evaluate import main as pz_eval
    from leaderboard.cli import main as pz_leaderboard

    with pytest.raises(SystemExit) as exc:
        pz_eval(["--algo", "none", "--scenario", "figure_eight_1", "--ray", "127.0.0.1:1",
                 "--out", str(tmp_path / "e.jsonl")])
    assert exc.value.code == 2 and "127.0.0.1:1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        pz_leaderboard(["baselines", "--db", str(tmp_path / "b.sqlite"), "--ray", "127.0.0.1:1"])
    assert exc.value.code == 2 and "127.0.0.1:1" in capsys.readouterr().err
    assert not (tmp_path / "e.jsonl").exists()
    if (tmp_path / "b.sqlite").exists():
        assert sqlite3.connect(tmp_path / "b.sqlite").execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 0


def _flaky(task: dict) -> int:
    """Dies (the whole worker process) on its first attempt when asked to, sleeps when asked to."""
    marker = Path(task["dir"]) / f"{task['i']}.tried"
    first = not marker.exists()
    marker.touch()
    if task.get("die") == "always" or (task.get("die") == "once" and first):
        os._exit(1)
    if task.get("sleep") and first:
        time.sleep(task["sleep"])
    if task.get("raise"):
        raise ValueError("bad task")
    return task["i"] * 10


def test_tasks_that_die_or_hang_are_retried_once_then_reported(cluster, tmp_path):
    tasks = [{"i": 0, "dir": str(tmp_path)}, {"i": 1, "dir": str(tmp_path), "die": "once"},
             {"i": 2, "dir": str(tmp_path), "die": "always"}, {"i": 3, "dir": str(tmp_path), "sleep": 60},
             {"i": 4, "dir": str(tmp_path), "raise": True}]
    out = {o.index: o for o in run_tasks(_flaky, tasks, ray=cluster, retries=1, timeout_s=8)}
    assert (out[0].value, out[0].attempts) == (0, 1)
    assert (out[1].value, out[1].error, out[1].attempts) == (10, None, 2)
    assert out[2].value is None and "worker failed" in out[2].error and out[2].attempts == 2
    assert (out[3].value, out[3].attempts) == (30, 2)  # timed out once, then ran quickly
    assert "ValueError: bad task" in out[4].error and out[4].attempts == 1  # an exception is not retried


def test_pz_eval_on_ray_gives_the_local_records(cluster):
    from agents.evaluate import evaluate

    args = (None, ["figure_eight_1", "grid_0"], range(10000, 10003))
    local = evaluate(*args, algo="expert")
    assert evaluate(*args, algo="expert", ray=cluster) == local
    ticks: list[int] = []
    assert evaluate(*args, algo="expert", workers=2, progress=ticks.append) == local  # in blocks of seeds
    assert sum(ticks) == 6 and len(ticks) > 2, ticks


def _episodes(db: Path, run_id: int) -> dict:
    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT scenario, seed, composite, metrics FROM episodes WHERE run_id = ?", (run_id,))
    return {(s, seed): (c, m) for s, seed, c, m in rows}


def test_leaderboard_on_ray_scores_the_local_numbers(cluster, tmp_path):
    db = tmp_path / "board.sqlite"
    local = scoring.score(HEURISTIC, suite=SUITE, db=db)
    on_ray = scoring.score(HEURISTIC, suite=SUITE, db=db, ray=cluster)
    conn = sqlite3.connect(db)
    status = dict(conn.execute("SELECT id, status FROM runs"))
    assert status[local] == status[on_ray] == "complete"
    assert _episodes(db, on_ray) == _episodes(db, local)
    assert len(_episodes(db, local)) == len(SUITE.scenarios("dev")) * len(SUITE.seeds("dev"))
    refs = scoring.score_references(suite=SUITE, db=db, ray=cluster, only=("none",))
    assert dict(conn.execute("SELECT id, status FROM runs"))[refs["none"]] == "complete"


def test_a_failing_submission_on_ray_is_a_recorded_failure(cluster, tmp_path):
    db = tmp_path / "board.sqlite"
    folder = python_submission(tmp_path / "crash", "crash", "raise RuntimeError('boom')")
    run = scoring.score(folder, suite=SUITE, db=db, ray=cluster)
    status, reason = sqlite3.connect(db).execute("SELECT status, reason FROM runs WHERE id = ?", (run,)).fetchone()
    assert status == "failed" and reason.startswith("policy-error")


def test_pz_train_on_ray_gives_the_local_weights(cluster, tmp_path):
    import torch

    from agents.train import main as pz_train

    cfg = tmp_path / "tiny.toml"
    cfg.write_text("frames_per_batch = 200\nminibatch = 100\nepochs = 2\neval_episodes = 1\n")
    common = ["--algo", "ppo-attn", "--scenario", "grid_0", "--frames", "600", "--seed", "3", "--workers", "2",
              "--config", str(cfg), "--quiet"]
    pz_train([*common, "--out", str(tmp_path / "local")])
    pz_train([*common, "--out", str(tmp_path / "ray"), "--ray", cluster])
    a, b = (torch.load(tmp_path / run / "checkpoints" / "final.pt", weights_only=False) for run in ("local", "ray"))
    for part in ("actor", "critic"):
        assert all(torch.equal(a[part][k], b[part][k]) for k in a[part]), part
    logs = [(tmp_path / run / "log.csv").read_text().splitlines() for run in ("local", "ray")]
    header = logs[0][0].split(",")
    same = [i for i, name in enumerate(header) if name not in ("fps",)]
    rows = [[[r.split(",")[i] for i in same] for r in log[1:]] for log in logs]
    assert len(rows[0]) == 3 and rows[0] == rows[1]  # batches 2 and 3 were collected with the updated weights


def test_pz_study_on_ray_runs_end_to_end(cluster, tmp_path, capsys):
    from test_study import TINY

    from agents import study
    from agents.evaluate import evaluate

    plan = tmp_path / "plan.toml"
    plan.write_text(TINY)
    with pytest.raises(SystemExit) as exc:
        study.main(["--plan", str(plan), "--out", str(tmp_path / "study"), "--workers", "2", "--ray", cluster])
    log = capsys.readouterr()
    assert exc.value.code == 0, log.out + log.err
    assert (tmp_path / "study" / "claims.md").is_file() and "--ray" in (tmp_path / "study" / "logs").glob(
        "train__*.log").__next__().read_text()
    for ref in ("none", "expert"):
        got = [json.loads(line) for line in (tmp_path / "study" / "eval" / "figure_eight_1" / f"{ref}.jsonl")
               .read_text().splitlines()]
        want = evaluate(None, ["figure_eight_1"], range(10000, 10002), algo=ref if ref == "expert" else None)
        assert [{**r, "system": ref} for r in want] == got
