"""pz-study: plans are validated strictly, a tiny study runs end to end and writes every table, plot and
the claims table, and a resumed study repeats nothing that finished."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agents import study

ROOT = Path(__file__).resolve().parents[1]

TABLES = ("table01_07_variants", "table04_rq1_overall", "table05_nsr", "table06_rq1_seen", "table08_rq2_unseen",
          "table09_preservation", "table10_rq2_overall", "table11_ttest", "table12_rq3_emissions",
          "table_fig10_equity_speed_cv", "recovered_share")
MARKS = {"held", "not held", "contradicted", "n/a"}

# The smallest study that still compares both algos with both references: one family, one seen and one
# unseen variant, 200 frames, 2 evaluation seeds (figure-eight episodes cost ~0.2-0.6 CPU-s).
TINY = """
seen = ["figure_eight_1"]
unseen = ["figure_eight_unseen"]
algos = ["ppo-attn", "ppo"]
train_seeds = [0]
frames = 200
eval_seeds = "10000-10001"
references = ["none", "expert"]
output = "unused"

[train_config]
eval_episodes = 1
"""


def _plan(tmp_path: Path, text: str = TINY) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(text)
    return path


def _main(capsys, *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        study.main(list(args))
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


@pytest.mark.parametrize("edit, key", [
    (("\nseen = ", "\nseens = "), "'seens'"),
    (("frames = 200", "frames = 'many'"), "'frames'"),
    (("frames = 200", "frames = {grid = 100}"), "'frames.grid'"),
    (('eval_seeds = "10000-10001"', 'eval_seeds = "10001-10000"'), "'eval_seeds'"),
    (('algos = ["ppo-attn", "ppo"]', 'algos = ["ppo-attn", "dqn"]'), "'algos'"),
    (('references = ["none", "expert"]', 'references = ["random"]'), "'references'"),
    (('unseen = ["figure_eight_unseen"]', 'unseen = ["grid_unseen"]'), "'unseen'"),
    (("train_seeds = [0]", "train_seeds = [true]"), "'train_seeds'"),
    (("[train_config]", "[cost]\nwarp = 2\n[train_config]"), "'cost.warp'"),
    (('output = "unused"\n', ""), "'output'"),
])
def test_a_bad_plan_is_an_error_naming_the_key(tmp_path, capsys, edit, key):
    path = _plan(tmp_path, TINY.replace(*edit))
    with pytest.raises(study.PlanError, match=key):
        study.load_plan(path)
    code, _, err = _main(capsys, "--plan", str(path), "--out", str(tmp_path / "out"), "--dry-run")
    assert code == 2 and key in err and "pz-study: error" in err
    assert not (tmp_path / "out").exists()


def test_shipped_plans_load():
    smoke = study.load_plan("smoke")
    assert set(smoke.algos) == {"ppo-attn", "ppo"} and len(set(smoke.families[v] for v in smoke.seen)) >= 2
    paper = study.load_plan("paper")
    assert len(paper.seen) == 11 and len(paper.unseen) == 4 and len(paper.eval_seeds) == 50
    assert paper.references == ("none", "expert")
    est = study.Study(paper, Path("unused"), workers=2).estimate()
    assert est["training_runs"] == 22 and est["eval_episodes"] == 3700
    assert est["total_cpu_s"] == pytest.approx(est["train_cpu_s"] + est["eval_cpu_s"])
    assert est["train_cpu_s"] > est["eval_cpu_s"] > 0
    # the estimate is the plan's own measured spend to within a quarter (docs/study/paper/cost.json,
    # 21.6 CPU-h; configs/study/paper.toml says why the estimate is lower): rates that drift from what
    # the runs cost make this fail
    spent = json.loads((ROOT / "docs" / "study" / "paper" / "cost.json").read_text())["total_cpu_s"]
    assert 0.75 < est["total_cpu_s"] / spent < 1.25, (est["total_cpu_s"], spent)


def test_statistics_and_marks():
    rng = np.random.default_rng(0)
    x, y = rng.normal(1.0, 0.1, 20), rng.normal(0.0, 0.1, 20)
    one = study.paired_stat(x, y)
    pooled = study.pooled_stat([(x, y)])
    assert math.isclose(one.lo, pooled.lo) and math.isclose(one.hi, pooled.hi) and math.isclose(one.p, pooled.p)
    assert study.verdict(+1, one) == "held" and study.verdict(-1, one) == "contradicted"
    noisy = study.paired_stat(x, x + rng.normal(0, 0.1, 20))  # a difference of 0 +- noise: p = 0.15
    assert noisy.p > 0.05 and noisy.lo < 0 < noisy.hi and study.verdict(+1, noisy) == "not held"
    assert study.verdict(+1, study.paired_stat(x, x)) == "not held"  # identical systems
    assert study.verdict(+1, study.paired_stat(x[:1], y[:1])) == "n/a"
    assert study.verdict(+1, study.Stat()) == "n/a"
    assert study.contiguous([1, 2, 3, 7, 8, 10]) == [(1, 3), (7, 2), (10, 1)]


def test_tiny_study_end_to_end_then_resume_repeats_nothing(tmp_path, capsys):
    plan, out = _plan(tmp_path), tmp_path / "study"
    code, log, err = _main(capsys, "--plan", str(plan), "--out", str(out), "--workers", "2")
    assert code == 0, log + err
    assert "estimate of the whole plan: training 2 runs, 400 frames" in log and "CPU-s" in log
    assert log.count("[start] train") == 2 and "study CPU so far" in log

    for name in TABLES:
        for ext in ("md", "csv"):
            assert (out / "tables" / f"{name}.{ext}").stat().st_size > 0, name
    assert (out / "tables" / "all_tables.md").is_file()
    for png in ("family_figure_eight.png", "learning_figure_eight_1.png"):
        assert (out / "plots" / png).read_bytes()[:4] == b"\x89PNG"
    evals = sorted(p.relative_to(out / "eval").as_posix() for p in (out / "eval").glob("*/*.jsonl"))
    assert evals == [f"{v}/{s}.jsonl" for v in ("figure_eight_1", "figure_eight_unseen")
                     for s in ("expert", "none", "ppo-attn__figure_eight_1__s0", "ppo__figure_eight_1__s0")]
    records = [json.loads(line) for line in (out / "eval/figure_eight_unseen/ppo__figure_eight_1__s0.jsonl")
               .read_text().splitlines()]
    assert [r["seed"] for r in records] == [10000, 10001] and {r["algo"] for r in records} == {"ppo"}

    with (out / "tables" / "recovered_share.csv").open() as f:
        shares = {(row["variant"], row["system"]) for row in csv.DictReader(f)}
    assert shares == {(v, s) for v in ("figure_eight_1", "figure_eight_unseen") for s in ("expert", "ppo", "ppo-attn")}

    with (out / "claims.csv").open() as f:
        claims = {row["key"]: row for row in csv.DictReader(f)}
    for key in ("rq1_crashes", "rq1_speed", "rq1_ttr", "rq1_te", "rq2_crashes", "rq2_throughput", "rq3_co2"):
        row = claims[key]
        assert row["headline"] == "True"
        for ref in ("ppo", "none", "expert"):
            assert row[f"ppo-attn_vs_{ref}_verdict"] in MARKS
    assert claims["rq1_speed"]["paper_pct"] == "71.0" and claims["rq1_speed"]["ppo-attn_vs_ppo_n"] == "2"
    md = (out / "claims.md").read_text()
    assert "-86.74%" in md and "+55.90%" in md and "ppo-attn vs none" in md and "ppo-attn vs expert" in md

    cost = json.loads((out / "cost.json").read_text())
    assert cost["estimate"]["training_runs"] == 2 and cost["total_cpu_s"] > 0
    tasks = cost["invocations"][0]["tasks"]
    assert len(tasks) == 6 and all(t["rc"] == 0 and t["cpu_s"] > 0 for t in tasks)

    # refused without --resume; with it, nothing is trained or evaluated again
    code, _, err = _main(capsys, "--plan", str(plan), "--out", str(out))
    assert code == 2 and "--resume" in err
    stamps = {p: p.stat().st_mtime_ns for p in [*out.glob("runs/*/checkpoints/final.pt"), *out.glob("eval/*/*.jsonl")]}
    assert len(stamps) == 10
    code, log, err = _main(capsys, "--plan", str(plan), "--out", str(out), "--workers", "2", "--resume")
    assert code == 0, log + err
    assert log.count("[skip] train") == 2 and "[start]" not in log
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert len(json.loads((out / "cost.json").read_text())["invocations"]) == 2
    # a fresh clone gives files new times in any order: checkpoints newer than their scores re-run nothing
    later = time.time() + 100
    for ckpt in out.glob("runs/*/checkpoints/final.pt"):
        os.utime(ckpt, (later, later))
    code, log, err = _main(capsys, "--plan", str(plan), "--out", str(out), "--resume")
    assert code == 0 and "[start]" not in log, log + err
    # --report rewrites tables and claims from what is there, running nothing
    (out / "claims.md").unlink()
    study.main(["--plan", str(plan), "--out", str(out), "--report"])
    assert "[start]" not in capsys.readouterr().out and "-86.74%" in (out / "claims.md").read_text()

    # a different plan does not resume this folder
    _plan(tmp_path, TINY.replace("frames = 200", "frames = 400"))
    code, _, err = _main(capsys, "--plan", str(plan), "--out", str(out), "--resume")
    assert code == 2 and "'frames'" in err


def test_a_failed_run_is_reported_and_the_study_goes_on(tmp_path, capsys, monkeypatch):
    """A pz-train that fails leaves its log's tail on the console, the other work goes on, the tables
    are written from what finished and the exit status is 1; no evaluation of the missing checkpoint."""
    real = study.Study.train_task

    def failing(self, run):
        task = real(self, run)
        if run.algo == "ppo":
            task.commands = [[sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"]]
        else:
            task.commands = [[sys.executable, "-c", "pass"]]  # "trains" nothing: no checkpoint
        return task

    monkeypatch.setattr(study.Study, "train_task", failing)
    plan = _plan(tmp_path, TINY.replace('references = ["none", "expert"]', "references = []"))
    code, log, _ = _main(capsys, "--plan", str(plan), "--out", str(tmp_path / "out"))
    assert code == 1
    assert "FAILED (exit status 3" in log and "| boom" in log and "FAILED (RuntimeError: pz-train left no" in log
    assert "2 task(s) failed" in log and "[start] eval" not in log
    assert not list((tmp_path / "out" / "eval").glob("*/*.jsonl"))
    assert (tmp_path / "out" / "claims.md").is_file()
    assert (tmp_path / "out" / "tables" / "table04_rq1_overall.md").is_file()


def test_a_run_trained_again_drops_its_old_scores(tmp_path):
    """Scores are matched to runs by name, not file times: retraining a run first deletes its scores."""
    st = study.Study(study.load_plan(_plan(tmp_path)), tmp_path / "out")
    run, other = st.train_runs()[:2]
    files = [st.eval_file(r.system, v) for r in (run, other) for v in st.eval_targets(r)]
    for f in files:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("{}\n")
    st.train_task(run).prepare()
    assert [f.exists() for f in files] == [False, False, True, True]


def test_a_family_table_gives_that_familys_runs_their_own_train_config(tmp_path):
    """``[train_config.<family>]`` merges over ``[train_config]`` for that family's runs only; a
    bad value in it is an error naming the table."""
    text = TINY + "[train_config.figure_eight]\nhold = 3\n"
    st = study.Study(study.load_plan(_plan(tmp_path, text)), tmp_path / "out")
    assert st.plan.family_train_config("figure_eight") == {"eval_episodes": 1, "hold": 3}
    assert st.plan.family_train_config("grid") == {"eval_episodes": 1}
    st.prepare_out(resume=False)
    path = tmp_path / "out" / "train_config__figure_eight.toml"
    assert path.is_file() and "hold = 3" in path.read_text()
    cmd = st.train_task(st.train_runs()[0]).commands[0]
    assert cmd[cmd.index("--config") + 1] == str(path) and "--resume" in cmd
    bad = _plan(tmp_path, TINY + "[train_config.figure_eight]\nhold = 0\n")
    with pytest.raises(study.PlanError, match="'train_config.figure_eight' is not a valid pz-train config"):
        study.Study(study.load_plan(bad), tmp_path / "bad").prepare_out(resume=False)
    with pytest.raises(study.PlanError, match="'train_config.figure_eight.frames' is not allowed"):
        study.load_plan(_plan(tmp_path, TINY + "[train_config.figure_eight]\nframes = 5\n"))


def test_a_plan_runs_pz_train_with_or_without_the_family_defaults(tmp_path):
    """By default pz-train applies the family's configs/train/families/ file; ``family_defaults =
    false`` passes --no-family-defaults (Table 2's protocol: the paper plan); a non-bool is an error."""
    on = study.Study(study.load_plan(_plan(tmp_path, TINY)), tmp_path / "on")
    assert on.plan.family_defaults and "--no-family-defaults" not in on.train_task(on.train_runs()[0]).commands[0]
    assert on.plan.fingerprint()["family_defaults"] is True
    off = study.Study(study.load_plan(_plan(tmp_path, "family_defaults = false\n" + TINY)), tmp_path / "off")
    assert "--no-family-defaults" in off.train_task(off.train_runs()[0]).commands[0]
    assert "family_defaults" not in off.plan.fingerprint()  # as studies begun before the files existed
    assert not study.load_plan("paper").family_defaults
    with pytest.raises(study.PlanError, match="'family_defaults' must be true or false"):
        study.load_plan(_plan(tmp_path, 'family_defaults = "yes"\n' + TINY))


def test_a_run_killed_half_way_is_kept_for_its_resume(tmp_path):
    """A run folder with a last checkpoint survives the task's preparation (pz-train --resume goes
    on from it); one without is cleared."""
    st = study.Study(study.load_plan(_plan(tmp_path)), tmp_path / "out")
    run, other = st.train_runs()[:2]
    (st.run_dir(run) / "checkpoints").mkdir(parents=True)
    (st.run_dir(run) / "checkpoints" / "last.pt").write_bytes(b"x")
    st.run_dir(other).mkdir(parents=True)
    (st.run_dir(other) / "log.csv").write_text("batch\n")
    st.train_task(run).prepare()
    st.train_task(other).prepare()
    assert (st.run_dir(run) / "checkpoints" / "last.pt").is_file() and not st.run_dir(other).exists()


def test_algo_variants_train_one_algo_with_two_configs(tmp_path):
    """``ALGO+NAME`` in ``algos`` trains ALGO with ``[algo_variants.NAME]`` over the plan's train config
    (its own --config file), is scored as its own system against the same checkpoint-free references,
    and enters the fingerprint; a bad variant is an error naming its key."""
    text = TINY.replace('algos = ["ppo-attn", "ppo"]', 'algos = ["ppo-attn", "ppo-attn+per_agent"]') + (
        '[algo_variants.per_agent]\nadvantage = "per_agent"\nratio = "agent"\nteam_spread = 0.0\n')
    plan = study.load_plan(_plan(tmp_path, text))
    assert plan.algos == ("ppo-attn", "ppo-attn+per_agent") and study.base_algo(plan.algos[1]) == "ppo-attn"
    assert plan.algo_train_config("figure_eight", "ppo-attn+per_agent") == {
        "eval_episodes": 1, "advantage": "per_agent", "ratio": "agent", "team_spread": 0.0}
    assert plan.algo_train_config("figure_eight", "ppo-attn") == {"eval_episodes": 1}
    assert plan.system_order == ("ppo-attn", "ppo-attn+per_agent", "none", "expert")
    assert plan.fingerprint()["algo_variants"]["per_agent"]["advantage"] == "per_agent"
    assert "algo_variants" not in study.load_plan(_plan(tmp_path)).fingerprint()  # older studies' fingerprint
    st = study.Study(plan, tmp_path / "out")
    st.prepare_out(resume=False)
    runs = {r.algo: r for r in st.train_runs()}
    cmd = st.train_task(runs["ppo-attn+per_agent"]).commands[0]
    config = tmp_path / "out" / "train_config__figure_eight__per_agent.toml"
    assert cmd[cmd.index("--algo") + 1] == "ppo-attn" and cmd[cmd.index("--config") + 1] == str(config)
    assert 'advantage = "per_agent"' in config.read_text()
    assert str(st.run_dir(runs["ppo-attn+per_agent"])).endswith("ppo-attn+per_agent__figure_eight_1__s0")
    plain = st.train_task(runs["ppo-attn"]).commands[0]
    assert plain[plain.index("--config") + 1] == str(tmp_path / "out" / "train_config.toml")
    ev = st.eval_task(runs["ppo-attn+per_agent"].system, ["figure_eight_1"], st.checkpoint(runs["ppo-attn+per_agent"]),
                      "ppo-attn+per_agent").commands[0]
    assert ev[ev.index("--algo") + 1] == "ppo-attn", "pz-eval checks the checkpoint's own algo"
    for bad, key in ((text.replace("ppo-attn+per_agent", "ppo-attn+other"), "'algos'"),
                     (text.replace("[algo_variants.per_agent]", "[algo_variants.unused]"), "'algos'"),
                     (text + "frames = 5\n", "'algo_variants.per_agent.frames'"),
                     (text.replace("team_spread = 0.0\n", ""), None)):
        if key is None:  # loads, but pz-train refuses it (the family's team spread): caught before anything is written
            with pytest.raises(study.PlanError, match="'algo_variants.per_agent' is not a valid pz-train config"):
                study.Study(study.load_plan(_plan(tmp_path, bad)), tmp_path / "bad").prepare_out(resume=False)
            assert not (tmp_path / "bad").exists()
        else:
            with pytest.raises(study.PlanError, match=key):
                study.load_plan(_plan(tmp_path, bad))


def test_the_credit_plan_compares_the_advantages_on_validation_seeds_only():
    plan = study.load_plan("credit_v5")
    assert plan.algos == ("ppo-attn", "ppo-attn+per_agent", "ppo-attn+joint_indep")
    assert plan.eval_seeds == tuple(range(90000, 90020)) and plan.train_config["eval_seed"] == 90000
    assert plan.algo_variants["per_agent"]["advantage"] == "per_agent" and plan.family_defaults
    est = study.Study(plan, Path("unused"), workers=2).estimate()
    assert est["training_runs"] == 18 and est["eval_episodes"] == 440
