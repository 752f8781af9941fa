"""The leaderboard with real scoring on a reduced suite: valid and broken submissions, the database,
determinism, statistics with known answers, and the rendered page."""

from __future__ import annotations

import json
import sqlite3
import textwrap
from pathlib import Path

import numpy as np
import pytest

from leaderboard import board, reasons, records, scoring, store
from leaderboard.stats import composite, iqm, probability_of_improvement, stratified_bootstrap
from leaderboard.submission import SubmissionError, load_submission
from leaderboard.suite import load_suite, read_test_seeds
from mixedautonomy_env.config import ConfigError

ROOT = Path(__file__).resolve().parent.parent
SUITE_FILE = Path(__file__).parent / "data" / "suite_small.toml"
SUITE = load_suite(SUITE_FILE)
HEURISTIC = ROOT / "leaderboard" / "examples" / "heuristic"

MANIFEST = """name = "{name}"
authors = ["Test Author"]
contact = "t@example.org"
description = "test entry"
algorithm = "test"
{policy}
"""


def python_submission(folder: Path, name: str, act_body: str, extra: str = "") -> Path:
    folder.mkdir(parents=True)
    (folder / "submission.toml").write_text(MANIFEST.format(name=name, policy='entry_point = "pol:make_policy"'))
    body = textwrap.indent(textwrap.dedent(act_body), " " * 8)
    code = (f"import numpy as np\n{extra}\n\nclass P:\n    def act(self, observations, present):\n{body}\n\n"
            "def make_policy(spec):\n    return P()\n")
    (folder / "pol.py").write_text(code)
    return folder


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("lb") / "board.sqlite"
    scoring.score_references(suite=SUITE, db=path)
    return path


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """An exported-policy submission: a tiny pz-train run on figure_eight_1 and grid_0."""
    from agents.train import main as train

    out = tmp_path_factory.mktemp("exported")
    cfg = out / "tiny.toml"
    cfg.write_text("frames_per_batch = 300\nepochs = 1\neval_episodes = 1\n[model]\ndim = 16\nheads = 2\n"
                   "ff_dim = 16\nhidden = 16\n")
    for sid in ("figure_eight_1", "grid_0"):
        train(["--algo", "ppo-attn", "--scenario", sid, "--frames", "300", "--out", str(out / sid),
               "--config", str(cfg), "--quiet"])
    sub = out / "submission"
    sub.mkdir()
    for sid, family in (("figure_eight_1", "figure_eight"), ("grid_0", "grid")):
        (sub / f"{family}.pt2").write_bytes((out / sid / "policy.pt2").read_bytes())
    (sub / "submission.toml").write_text(MANIFEST.format(
        name="tiny-attn", policy='[policy]\nfigure_eight = "figure_eight.pt2"\ngrid = "grid.pt2"'))
    return sub


def run_row(db: Path, run_id: int) -> tuple[str, str | None, int]:
    conn = sqlite3.connect(db)
    status, reason = conn.execute("SELECT status, reason FROM runs WHERE id = ?", (run_id,)).fetchone()
    n = conn.execute("SELECT COUNT(*) FROM episodes WHERE run_id = ?", (run_id,)).fetchone()[0]
    return status, reason, n


def test_valid_exported_and_python_submissions_score_and_rank(db, exported):
    ticks: list[int] = []  # the progress callback, fed from episodes written by the worker processes
    exp_run = scoring.score(exported, suite=SUITE, db=db, workers=2, progress=ticks.append)
    py_run = scoring.score(HEURISTIC, suite=SUITE, db=db)
    assert sum(ticks) == 4 and all(t > 0 for t in ticks), ticks
    for run in (exp_run, py_run):
        status, reason, n = run_row(db, run)
        assert (status, reason, n) == ("complete", None, 4)
    table = board.standings(store.connect(db), SUITE, "dev")
    names = [e["name"] for e in table["entries"]]
    assert {"tiny-attn", "heuristic-example", "none", "expert"} <= set(names)
    iqms = [e["iqm"] for e in table["entries"]]
    ranked = [x for x in iqms if not np.isnan(x)]
    assert iqms[:len(ranked)] == sorted(ranked, reverse=True), "ranked by IQM, entries without a share last"
    none = next(e for e in table["entries"] if e["name"] == "none")
    assert none["counted"] + sum(none["left_out"].values()) == none["episodes"] == 4
    if none["counted"]:  # seeds where the faults cost at least 1% of the twin's vehicle-hours
        assert none["iqm"] == 0.0 and none["ci"] == (0.0, 0.0) and none["p_vs_none"] == pytest.approx(0.5)
        assert none["crash_diff"] == 0.0


def test_same_submission_twice_same_numbers(db):
    ticks: list[int] = []
    a = scoring.score(HEURISTIC, suite=SUITE, db=db, progress=ticks.append)  # in this process
    b = scoring.score(HEURISTIC, suite=SUITE, db=db)
    assert sum(ticks) == 4, ticks
    conn = store.connect(db)
    rows = [[(r["scenario"], r["seed"], r["composite"], r["mean_speed_kmh"], r["crashes"])
             for r in store.episodes(conn, run)] for run in (a, b)]
    assert rows[0] == rows[1] and len(rows[0]) == 4


BROKEN = {  # the recorded reason: a fixed category and a detail written by the scorer
    "wrong_shape": ("return {a: [0.1, 0.2] for a in observations}", "", "bad-action: the action for a CAV must have "
                    "shape (1,)"),
    "nan_action": ("return {a: float('nan') for a in observations}", "", "bad-action: actions must be finite"),
    "raises": ("raise RuntimeError('boom in act')", "", "policy-error: RuntimeError in act()"),
    "endless": ("while True:\n    pass", "", "timeout: act() took longer than 5 s"),
    "memory_hog": ("blob = bytearray(8 * 1024**3)\nreturn {}", "", "memory-limit: MemoryError in act()"),
    "network": ("import socket\nsocket.create_connection(('127.0.0.1', 9))\nreturn {}", "",
                "policy-error: ConnectionRefusedError in act()|policy-error: OSError in act()"),
    "wrong_agent": ("return {'cav_99': 0.0}", "", "bad-action: an action for an unknown agent"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_submissions_are_recorded_failures(case, db, tmp_path):
    body, extra, reason = BROKEN[case]
    conn = store.connect(db)
    before = conn.execute("SELECT id, status FROM runs ORDER BY id").fetchall()
    episodes_before = conn.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    run = scoring.score(python_submission(tmp_path / case, case, body, extra), suite=SUITE, db=db)
    status, why, _ = run_row(db, run)
    assert status == "failed"
    assert any(why.startswith(part) for part in reason.split("|")), why
    assert why.endswith("(scenario figure_eight_1, episode 0)") and reasons.public(why) == why
    after = conn.execute("SELECT id, status FROM runs ORDER BY id").fetchall()
    assert after[:len(before)] == before, "earlier runs are untouched"
    assert conn.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] >= episodes_before
    if case == "raises":  # the policy's own text stays in the operator's log
        assert "boom" not in why
        log = [json.loads(line) for line in reasons.log_path(db).read_text().splitlines()]
        assert any(e["run_id"] == run and "boom in act" in e["raw"] for e in log)


@pytest.mark.parametrize("setup, reason", [
    (lambda d: None, "submission.toml is missing"),
    (lambda d: (d / "submission.toml").write_text("name = [unclosed"), "not valid TOML"),
    (lambda d: (d / "submission.toml").write_text(MANIFEST.format(name="x", policy='policy = "nope.pt2"')),
     "policy file 'nope.pt2' (family bottleneck) is missing"),
    (lambda d: (d / "submission.toml").write_text('name = "x"\npolicy = "p.pt2"\ncolour = "red"\n'),
     "missing field 'authors'"),
])
def test_malformed_submissions_are_recorded_failures(setup, reason, db, tmp_path):
    folder = tmp_path / "bad"
    folder.mkdir()
    setup(folder)
    run = scoring.score(folder, suite=SUITE, db=db)
    status, why, n = run_row(db, run)
    assert status == "failed" and reason in why and n == 0
    with pytest.raises(SubmissionError, match="is not valid"):
        load_submission(folder)


def _with_hold(source: Path, target: Path, hold) -> Path:
    """A copy of an exported program whose metadata declares ``hold`` (None: no ``hold`` at all)."""
    import zipfile

    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith("/extra/meta.json"):
                meta = {k: v for k, v in json.loads(data).items() if k != "hold"}
                data = json.dumps(meta if hold is None else {**meta, "hold": hold}).encode()
            dst.writestr(info, data)
    return target


def test_a_held_program_is_scored_the_way_pz_eval_runs_it(tmp_path, db):
    """A program exported from a ``hold`` = 3 run is asked once per 3 steps, its actions held in
    between: each of its leaderboard episodes equals the evaluation protocol's ``run_episode`` with
    ``hold=3``. A hold outside 1-100 is refused before scoring; a program without one acts every step."""
    import mixedautonomy_env as ma
    from agents.evaluate import CheckpointPolicy, episode_policy, load_policy_source
    from mixedautonomy_env.protocol import run_episode

    source = ROOT / "leaderboard" / "baselines" / "ppo-attn" / "figure_eight.pt2"
    held = _with_hold(source, tmp_path / "held.pt2", 3)
    (tmp_path / "grid.pt2").write_bytes((source.parent / "grid.pt2").read_bytes())  # the suite has a grid too
    manifest = MANIFEST.format(name="held", policy='[policy]\nfigure_eight = "held.pt2"\ngrid = "grid.pt2"')
    (tmp_path / "submission.toml").write_text(manifest)
    assert load_submission(tmp_path).holds == {"figure_eight": 3}
    run = scoring.score(tmp_path, suite=SUITE, db=db)
    assert run_row(db, run)[:2] == ("complete", None)
    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT scenario, seed, metrics FROM episodes WHERE run_id = ? AND scenario LIKE "
                        "'figure_eight%'", (run,)).fetchall()
    assert len(rows) == 2
    policy = CheckpointPolicy(load_policy_source(held))
    assert policy.hold == 3
    every_step = []
    for sid, seed, metrics in rows:
        env = ma.parallel_env(sid, **scoring.env_overrides(SUITE, sid))
        try:
            act = episode_policy(env, policy, False)
            direct = run_episode(env, act, seed, hold=policy.hold)
            every_step.append(run_episode(env, act, seed)["mean_speed_kmh"] != direct["mean_speed_kmh"])
        finally:
            env.close()
        assert json.loads(metrics)["mean_speed_kmh"] == pytest.approx(direct["mean_speed_kmh"], abs=1e-9)
    assert any(every_step), "holding must change these episodes, or this test shows nothing"
    _with_hold(source, tmp_path / "held.pt2", 500)
    with pytest.raises(SubmissionError, match="declares hold = 500"):
        load_submission(tmp_path)
    _with_hold(source, tmp_path / "plain.pt2", None)  # no hold in its meta: 1
    (tmp_path / "submission.toml").write_text(MANIFEST.format(name="ok", policy='[policy]\nfigure_eight = "plain.pt2"'))
    sub = load_submission(tmp_path)
    assert sub.policies == {"figure_eight": "plain.pt2"} and sub.holds == {}


def test_manifest_checks_report_every_problem(tmp_path):
    (tmp_path / "submission.toml").write_text('name = ""\nauthors = "me"\ncolour = "red"\nentry_point = "nomodule"\n')
    with pytest.raises(SubmissionError) as err:
        load_submission(tmp_path)
    text = str(err.value)
    for part in ("'name' must be a non-empty str", "'authors' must be a non-empty list", "unknown field 'colour'",
                 "missing field 'contact'", "entry_point must look like 'module:function'"):
        assert part in text


def test_bootstrap_against_known_answers():
    constant = {"a": np.full(20, 0.7), "b": np.full(30, 0.7)}
    assert stratified_bootstrap(constant, iqm, reps=200) == pytest.approx((0.7, 0.7, 0.7))
    rng = np.random.default_rng(1)
    sample = rng.normal(3.0, 2.0, 400)
    point, lo, hi = stratified_bootstrap({"t": sample}, np.mean, reps=4000, seed=2)
    half = 1.96 * sample.std(ddof=1) / np.sqrt(len(sample))  # the normal-theory 95% interval of the mean
    assert point == pytest.approx(sample.mean())
    assert lo == pytest.approx(sample.mean() - half, abs=0.05) and hi == pytest.approx(sample.mean() + half, abs=0.05)
    assert iqm(np.arange(8.0)) == pytest.approx(np.mean([2, 3, 4, 5]))
    assert probability_of_improvement({"s": {1: 2.0, 2: 3.0}}, {"s": {1: 1.0, 2: 3.0}}) == pytest.approx((1 + 0.5) / 2)
    # paired by seed: x loses on both seeds (unpaired, its 9 would beat y's 6 and score 1/4)
    assert probability_of_improvement({"s": {1: 5.0, 2: 9.0}}, {"s": {1: 6.0, 2: 10.0}}) == 0.0


def _stored_board(tmp_path: Path, rows: dict[str, dict[int, dict]]) -> dict:
    """A board from hand-written episode metrics: name -> seed -> metrics, on figure_eight_1."""
    conn = store.connect(tmp_path / "b.sqlite")
    for name, by_seed in rows.items():
        kind = "reference" if name in ("none", "expert") else "submission"
        run = store.start_run(conn, name=name, kind=kind, algorithm=name, digest="", split="dev",
                              suite_version=SUITE.version, versions={}, info={})
        for seed, metrics in by_seed.items():
            store.add_episode(conn, run, "figure_eight_1", seed, 0.0, metrics)
        store.finish_run(conn, run, "complete")
    return board.standings(conn, SUITE, "dev")


def test_board_ranks_on_the_recovered_share_and_names_left_out_seeds(tmp_path):
    """Ranked by the IQM of 1 - fault_delay_vh / none's on the same seed (the seeds' own spread, 2 to 4
    veh-h under none, cancels); the expert is an entry, not the scale; crashes sit beside the share; an
    entry's seed without a no-recovery partner, and an older database's rows without the v5 keys, are
    left out and named in the note."""
    def m(delay, crashes=0):
        return {"crashes": crashes, "ttr_s": 30.0, "nsr": 1, "mean_speed_kmh": 20.0, "fault_delay_vh": delay,
                "twin_vehicle_hours": 100.0, "nominal_gain_vh": 0.0}

    old = {"crashes": 0, "ttr_s": None, "nsr": 0, "mean_speed_kmh": 0.0}  # a v4 row: no twin keys
    table = _stored_board(tmp_path, {
        "none": {1: m(2.0), 2: m(4.0)}, "expert": {1: m(1.0), 2: m(1.0)},
        "better": {1: m(1.0, crashes=1), 2: m(3.0), 3: m(0.5)}, "old": {1: old, 2: old}})
    e = {x["name"]: x for x in table["entries"]}
    assert [x["name"] for x in table["entries"]] == ["expert", "better", "none", "old"]
    assert e["expert"]["iqm"] == pytest.approx((0.5 + 0.75) / 2) and e["expert"]["p_vs_none"] == 1.0
    assert e["better"]["iqm"] == pytest.approx((0.5 + 0.25) / 2) and e["better"]["counted"] == 2
    assert e["better"]["crashes"] == pytest.approx(1 / 3) and e["better"]["crash_diff"] == pytest.approx(0.5)
    assert e["better"]["fault_delay_vh"] == pytest.approx(4.5 / 3) and e["better"]["ttr_s"] == 30.0
    assert (e["none"]["iqm"], e["none"]["ci"], e["none"]["p_vs_none"]) == (0.0, (0.0, 0.0), 0.5)
    assert np.isnan(e["old"]["iqm"]) and e["old"]["left_out"]["no-twin"] == 2
    assert "at least 1% of the twin's vehicle-hours" in table["note"]
    assert "better 1 (1 no no-recovery episode)" in table["note"] and "old 2 (2 no twin)" in table["note"]
    text = board.text_table(table)
    assert "recovered IQM" in text and "crashes - none" in text and "+0.50" in text and "2/3" in text
    assert "P(>expert)" not in text


def test_board_without_the_no_recovery_reference_says_so(tmp_path):
    table = _stored_board(tmp_path, {"expert": {1: {"crashes": 0, "fault_delay_vh": 1.0}}})
    assert np.isnan(table["entries"][0]["iqm"]) and "not scored yet" in table["note"]


def test_composite_by_hand():
    m = {"mean_speed_kmh": 30.0, "crashes": 2, "ttr_s": 40.0, "nsr": 1, "unrecovered": 1}
    assert composite(m) == pytest.approx(30 - 10 - 2 + 5)
    assert composite({**m, "ttr_s": None, "nsr": 0, "unrecovered": 0}) == pytest.approx(30 - 10 + 10)


def test_rendered_page_contains_every_entry(db, tmp_path):
    conn = store.connect(db)
    files = board.render(conn, SUITE, ("dev",), tmp_path / "site")
    page = (tmp_path / "site" / "index.html").read_text()
    md = (tmp_path / "site" / "leaderboard.md").read_text()
    for run in store.latest_runs(conn, "dev", SUITE.version):
        assert run["name"] in page and run["name"] in md
    assert any(f.suffix == ".png" for f in files) and all(f.exists() for f in files)


def _board_files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_the_board_renders_the_same_from_its_exported_records(db, tmp_path):
    """pz-leaderboard export writes what the board reads (per split the latest finished run of each
    entry and its episodes, public fields only, never the test split); render --records rebuilds
    leaderboard.md, index.html and the plots byte for byte; the same database exports the same bytes."""
    from leaderboard.cli import main as cli

    path = tmp_path / "board.sqlite"  # the scored references of the module's database, and more
    with sqlite3.connect(db) as src, sqlite3.connect(path) as dst:
        src.backup(dst)
    conn = store.connect(path)
    none = next(r for r in store.latest_runs(conn, "dev", SUITE.version) if r["name"] == "none")
    metrics = store.episodes(conn, none["id"])[0]
    metrics = {k: v for k, v in metrics.items() if k not in ("scenario", "seed", "composite")}

    def run(name, split, status, reason=None, scale=1.0, info=None):
        rid = store.start_run(conn, name=name, kind="submission", algorithm="hand", digest="d-" + name, split=split,
                              suite_version=SUITE.version, versions={"numpy": "1"}, info=info or {})
        for seed in SUITE.seeds("dev"):
            m = {**metrics, "fault_delay_vh": (metrics.get("fault_delay_vh") or 1.0) * scale}
            store.add_episode(conn, rid, "figure_eight_unseen" if split == "unseen" else "figure_eight_1", seed,
                              float(seed) * scale, m)
        if status != "running":
            store.finish_run(conn, rid, status, reason)
        return rid

    superseded = run("twice", "dev", "complete", scale=3.0)
    run("twice", "dev", "complete", scale=0.5, info={"contact": "secret@example.org"})
    run("broken <b>", "dev", "failed", reason="policy-error: RuntimeError in act() (scenario figure_eight_1, "
        "episode 0)")
    run("none", "unseen", "complete")
    run("unseen-entry", "unseen", "complete", scale=0.8)
    hidden = [run("private", "test", "complete"), run("in-flight", "dev", "running")]
    conn.close()

    common = ["--db", str(path), "--suite", str(SUITE_FILE)]
    cli(["render", *common, "--out", str(tmp_path / "from_db")])
    cli(["export", *common, "--out", str(tmp_path / "records")])
    cli(["render", "--records", str(tmp_path / "records"), "--suite", str(SUITE_FILE), "--out",
         str(tmp_path / "from_records")])
    from_db, from_records = _board_files(tmp_path / "from_db"), _board_files(tmp_path / "from_records")
    assert from_records == from_db and {"leaderboard.md", "index.html"} < set(from_db)
    assert "unseen-entry" in from_db["leaderboard.md"].decode() and any(n.endswith(".png") for n in from_db)

    exported = _board_files(tmp_path / "records")
    assert set(exported) == set(records.FILES)
    cli(["export", *common, "--out", str(tmp_path / "again")])
    assert _board_files(tmp_path / "again") == {**exported, "meta.json": exported["meta.json"].replace(
        b"/records", b"/again")}
    runs = [json.loads(line) for line in exported["runs.jsonl"].decode().splitlines()]
    assert {r["split"] for r in runs} == {"dev", "unseen"}
    ids = {r["id"] for r in runs}
    assert superseded not in ids and not ids & set(hidden)
    assert "broken b" in {r["name"] for r in runs}, "names as the board shows them"
    text = exported["runs.jsonl"].decode()
    assert "secret@example.org" not in text and "scorer" not in text and "info" not in text
    meta = json.loads(exported["meta.json"])
    assert (meta["suite_version"], meta["splits"], meta["runs"]) == (SUITE.version, ["dev", "unseen"], len(runs))


def test_records_are_refused_for_another_suite_or_a_split_they_lack(tmp_path, capsys):
    from leaderboard.cli import main as cli

    conn = store.connect(tmp_path / "b.sqlite")
    rid = store.start_run(conn, name="none", kind="reference", algorithm="none", digest="-", split="dev",
                          suite_version=SUITE.version, versions={}, info={})
    store.add_episode(conn, rid, "figure_eight_1", 1, 0.0, {"crashes": 0, "fault_delay_vh": 1.0})
    store.finish_run(conn, rid, "complete")
    with pytest.raises(ConfigError, match="seeds are private"):
        records.export(conn, SUITE, ("dev", "test"), tmp_path / "r")
    with pytest.raises(ConfigError, match="nothing to export"):
        records.export(conn, SUITE, ("unseen",), tmp_path / "r")
    records.export(conn, SUITE, ("dev",), tmp_path / "r")
    assert records.load(tmp_path / "r", SUITE, ("dev",)).execute("SELECT COUNT(*) FROM episodes").fetchone() == (1,)
    with pytest.raises(ConfigError, match="hold no split 'unseen'"):
        records.load(tmp_path / "r", SUITE, ("dev", "unseen"))
    other = type(SUITE)(**{**SUITE.__dict__, "version": "test-2"})
    with pytest.raises(ConfigError, match="suite vtest-1, the suite is vtest-2"):
        records.load(tmp_path / "r", other, ("dev",))
    with pytest.raises(ConfigError, match="missing"):
        records.load(tmp_path / "nowhere", SUITE, ("dev",))
    with pytest.raises(SystemExit) as err:
        cli(["export", "--db", str(tmp_path / "no.sqlite"), "--suite", str(SUITE_FILE), "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and "no database" in capsys.readouterr().err and not (tmp_path / "no.sqlite").exists()


def test_splits_seeds_and_versions(tmp_path, monkeypatch, db):
    assert SUITE.scenarios("unseen") == ("figure_eight_unseen",) and SUITE.seeds("dev") == (1, 2)
    monkeypatch.delenv("MIXEDAUTONOMY_TEST_SEEDS", raising=False)
    with pytest.raises(ConfigError, match="held-out seeds"):
        SUITE.seeds("test")
    (tmp_path / "seeds.txt").write_text("7, 8\n9")
    assert read_test_seeds(tmp_path / "seeds.txt") == (7, 8, 9)
    monkeypatch.setenv("MIXEDAUTONOMY_TEST_SEEDS", "11,12")
    assert SUITE.seeds("test") == (11, 12)
    other = type(SUITE)(**{**SUITE.__dict__, "version": "test-2"})
    assert board.standings(store.connect(db), other, "dev")["entries"] == [], "versions never mix"
    with pytest.raises(ConfigError, match="unknown split"):
        SUITE.scenarios("final")


def test_the_policy_host_reads_the_programs_contract_not_its_own_copy():
    """The sandboxed host sizes and pads an exported program's inputs from its meta.json (feature names,
    min_agents); a program exported for another observation layout is refused with a clear error."""
    pytest.importorskip("torch")
    import importlib.util

    import mixedautonomy_env as ma

    spec_ = importlib.util.spec_from_file_location("policy_host", ROOT / "leaderboard" / "policy_host.py")
    host = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(host)
    env = ma.parallel_env("figure_eight_1")
    try:
        spec = scoring.policy_spec(env)
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    program = ROOT / "leaderboard" / "baselines" / "ppo-attn" / "figure_eight.pt2"
    one = {**spec, "agents": ["cav_0"]}  # one CAV: padded to the program's min_agents
    actions = host.ExportedPolicy(program, one).act({"cav_0": obs["cav_0"]}, {"cav_0": 1})
    assert set(actions) == {"cav_0"} and np.isfinite(actions["cav_0"])
    with pytest.raises(ValueError, match="exported for cav_features"):
        host.ExportedPolicy(program, {**spec, "cav_features": spec["cav_features"][:-1]})
