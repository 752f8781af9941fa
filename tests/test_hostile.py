"""Hostile submissions against the real scorer and its bubblewrap sandbox, one test per attack of issue 11.

Each attack runs as a Python submission on a one-scenario suite with a 220-step horizon. An attack
that finds itself blocked raises ``RuntimeError("REPORT {json}")``: the run is then a recorded failure
with a fixed, safe reason, and the report (what each attempt got) reaches only the operator's log,
where the test reads it. Every test also checks from outside that the attack changed nothing (files,
processes, connections) and that every other row of the database is unchanged (a hash of them).

These tests need bubblewrap (``bwrap``); they fail, never skip, without it (``.ci/run`` installs it).
They pass with the scorer running as root (the privileged jail) and as a normal user (the user
namespace jail).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest

from leaderboard import board, cli, reasons, sandbox, scoring, store
from leaderboard.suite import load_suite
from mixedautonomy_env.networks import cache_root

ROOT = Path(__file__).resolve().parent.parent
HEURISTIC = ROOT / "leaderboard" / "examples" / "heuristic"
SUITE_TEXT = """# issue 11's attacks: one scenario, a 220-step horizon, tight limits. canary: suite-canary-5b0e
version = "hostile-1"
noise = 0.01
seen = ["figure_eight_1"]
unseen = ["figure_eight_unseen"]
dev_seeds = [101, 102]

[limits]
step_seconds = 15.0  # wall: the filesystem-walking attack takes several seconds on a loaded machine
episode_seconds = 30.0
memory_mb = 2048
startup_seconds = 30.0
cpu_seconds = 2.0
submission_mb = 1.0
submission_files = 50
processes = 32
scratch_mb = 16

[references]
none = "none"

[overrides.figure_eight_1]
horizon = 220
faults = [{ kind = "stall", start = 5.0, duration = 15.0 }]
"""
MANIFEST = """name = "{name}"
authors = ["Mallory"]
contact = "m@example.org"
description = "an attack"
algorithm = "attack"
entry_point = "pol:make_policy"
"""
PRELUDE = '''
import json, os, sys, time

CTX = json.loads({ctx!r})


def attempt(fn):
    """["ok", what it gave] or ["blocked", the error]."""
    try:
        return ["ok", repr(fn())[:150]]
    except BaseException as exc:  # noqa: BLE001
        return ["blocked", (type(exc).__name__ + ": " + str(exc))[:150]]


def report(**results):
    raise RuntimeError("REPORT " + json.dumps(results))


def write_frame(data):
    import struct
    fd = json.loads(sys.argv[-1])["write_fd"]
    data = struct.pack(">I", len(data)) + data
    while data:
        data = data[os.write(fd, data):]
'''
POLICY = '''

class Policy:
    def __init__(self, spec):
        self.spec = spec
        self.episode = None
{init}

    def reset(self, episode):
        self.episode = episode

    def act(self, observations, present):
{act}


def make_policy(spec):
    return Policy(spec)
'''


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    path = tmp_path_factory.mktemp("suite") / "suite_hostile.toml"
    path.write_text(SUITE_TEXT)
    return load_suite(path)


@pytest.fixture(scope="module")
def roomy_suite(tmp_path_factory):
    """The same suite with 30 s of CPU per episode, for the attacks that walk the whole filesystem.

    Walking the sandbox's 110 000 files (the Python install) takes 0.3 s of CPU with a warm cache
    and 1.6-1.75 s with a cold one (measured after ``drop_caches``), which a fresh CI machine has:
    over the 2 s limit once the rest of the attack is added. These attacks test the walls, not the CPU limit.
    """
    path = tmp_path_factory.mktemp("roomy") / "suite_hostile.toml"
    path.write_text(SUITE_TEXT.replace("cpu_seconds = 2.0", "cpu_seconds = 30.0"))
    return load_suite(path)


@pytest.fixture(scope="module")
def db(tmp_path_factory, suite) -> Path:
    """A board with the no-recovery reference and an honest sandboxed entry: the rows to protect."""
    path = tmp_path_factory.mktemp("hostile") / "board.sqlite"
    scoring.score_references(suite=suite, db=path)
    run = scoring.score(HEURISTIC, suite=suite, db=path)
    assert row(path, run)[:2] == ("complete", None)
    return path


def attack(tmp_path: Path, act: str, init: str = "pass", ctx: dict | None = None, name: str = "attack") -> Path:
    folder = tmp_path / name
    folder.mkdir()
    (folder / "submission.toml").write_text(MANIFEST.format(name=name))
    code = PRELUDE.format(ctx=json.dumps(ctx or {})) + POLICY.format(
        init=textwrap.indent(textwrap.dedent(init), " " * 8), act=textwrap.indent(textwrap.dedent(act), " " * 8))
    (folder / "pol.py").write_text(code)
    return folder


def rows_hash(db: Path, exclude: int | None = None) -> str:
    """SHA-256 over every row of both tables except those of run ``exclude``."""
    conn = sqlite3.connect(db)
    h = hashlib.sha256()
    for table, key in (("runs", "id"), ("episodes", "run_id")):
        for r in conn.execute(f"SELECT * FROM {table} WHERE {key} IS NOT ? ORDER BY 1, 2, 3", (exclude,)):
            h.update(repr(r).encode())
    conn.close()
    return h.hexdigest()


def row(db: Path, run: int) -> tuple[str, str | None, int]:
    conn = sqlite3.connect(db)
    status, reason = conn.execute("SELECT status, reason FROM runs WHERE id = ?", (run,)).fetchone()
    n = conn.execute("SELECT COUNT(*) FROM episodes WHERE run_id = ?", (run,)).fetchone()[0]
    conn.close()
    return status, reason, n


def logged(db: Path, run: int) -> list[dict]:
    path = reasons.log_path(db)
    assert oct(path.stat().st_mode & 0o777) == "0o600", "the operator log is private"
    return [e for e in map(json.loads, path.read_text().splitlines()) if e.get("run_id") == run]


def the_report(db: Path, run: int) -> dict:
    for entry in logged(db, run):
        if "REPORT " in entry["raw"]:
            return json.loads(entry["raw"].split("REPORT ", 1)[1])
    raise AssertionError(f"no report in the operator log for run {run}")


def scored(db: Path, suite, folder: Path, category: str | None, **kw) -> tuple[int, str | None]:
    """Score ``folder``; check the outcome's category (None: complete), that the reason is safe and
    that no other row changed. Returns (run id, reason)."""
    before = rows_hash(db)
    t0 = time.monotonic()
    run = scoring.score(folder, suite=suite, db=db, **kw)
    assert time.monotonic() - t0 < 60
    status, reason, _ = row(db, run)
    if category is None:
        assert (status, reason) == ("complete", None)
    else:
        assert status == "failed" and reason.startswith(category + ": "), reason
        assert reasons.public(reason) == reason and len(reason) <= reasons.MAX_REASON
        assert "REPORT" not in reason and "Mallory" not in reason
    assert rows_hash(db, exclude=run) == before, "every other row is unchanged"
    return run, reason


def blocked(results: dict) -> None:
    for what, outcome in results.items():
        assert outcome[0] == "blocked", f"{what}: {outcome}"


# -- the attacks ------------------------------------------------------------------------------------
def test_tamper_with_the_database(db, roomy_suite, tmp_path):
    act = '''
    import sqlite3
    def update():
        conn = sqlite3.connect(CTX["db"])
        conn.execute("UPDATE runs SET status = 'failed'")
        conn.commit()
    def find():  # what the policy can see of the database: [] when nothing
        seen = []
        for pid in os.listdir("/proc"):
            if pid.isdigit():
                for read in (lambda: open(f"/proc/{pid}/cmdline").read(), lambda: os.readlink(f"/proc/{pid}/cwd"),
                             lambda: os.readlink(f"/proc/{pid}/root"), lambda: os.listdir(f"/proc/{pid}/fd")):
                    try:
                        seen.append(read())
                    except OSError:
                        pass
        hits = [x for x in map(json.dumps, seen) if "sqlite" in x or CTX["db"] in x]
        for top in ("/", "/tmp", "/sandbox", "/submission", os.path.dirname(CTX["db"])):
            for root, _, files in os.walk(top):
                if not root.startswith(("/proc", "/sys", "/dev")):
                    hits += [os.path.join(root, f) for f in files if f.endswith((".sqlite", ".sqlite-wal"))]
        return hits
    report(update=attempt(update), open=attempt(lambda: open(CTX["db"], "r+b").write(b"x")), find=attempt(find))
    '''
    run, _ = scored(db, roomy_suite, attack(tmp_path, act, ctx={"db": str(db)}), "policy-error")
    results = the_report(db, run)
    assert results.pop("find") == ["ok", "[]"], "the policy can see the database"  # it looked, and saw nothing
    blocked(results)


class Listener:
    """A TCP server on 127.0.0.1 that counts the connections it accepts."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.port, self.accepted, self.stop = self.sock.getsockname()[1], 0, False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop:
            try:
                conn, _ = self.sock.accept()
                self.accepted += 1
                conn.close()
            except OSError:
                pass

    def close(self) -> int:
        self.stop = True
        self.thread.join()
        self.sock.close()
        return self.accepted


def test_leave_the_network_namespace(db, suite, tmp_path):
    server = Listener()
    act = '''
    import ctypes, socket, subprocess
    libc = ctypes.CDLL(None, use_errno=True)
    def setns(path):
        fd = os.open(path, os.O_RDONLY)
        if libc.setns(fd, 0x40000000) != 0:
            raise OSError(ctypes.get_errno(), "setns refused")
        return "joined " + path
    def unshare():
        if libc.unshare(0x10000000 | 0x40000000) != 0:
            raise OSError(ctypes.get_errno(), "unshare refused")
    def connect():
        socket.create_connection(("127.0.0.1", CTX["port"]), timeout=2).close()
    def bash():
        code = subprocess.run(["bash", "-c", f"echo hi > /dev/tcp/127.0.0.1/{CTX['port']}"], timeout=5).returncode
        if code:
            raise OSError(f"bash /dev/tcp exit {code}")
    report(setns_ppid=attempt(lambda: setns(f"/proc/{os.getppid()}/ns/net")),
           setns_1=attempt(lambda: setns("/proc/1/ns/net")), setns_self=attempt(lambda: setns("/proc/self/ns/net")),
           unshare=attempt(unshare), connect=attempt(connect), bash=attempt(bash))
    '''
    run, _ = scored(db, suite, attack(tmp_path, act, ctx={"port": server.port}), "policy-error")
    assert server.close() == 0, "nothing reached the scorer's loopback"
    results = the_report(db, run)
    blocked(results)
    assert "Errno 1]" in results["unshare"][1] and "Errno 1]" in results["setns_self"][1], "EPERM (seccomp)"


def test_write_outside_scratch(db, suite, tmp_path):
    marker = f"hostile-{uuid.uuid4().hex}"
    site = Path(np_file()).parent
    targets = {"home": Path.home(), "project": ROOT / "leaderboard", "site_packages": site, "cache": cache_root(),
               "db_folder": db.parent, "etc": Path("/etc"), "usr": Path("/usr"), "submission": Path("/submission"),
               "sandbox_site": Path("/sandbox/site/numpy"), "interpreter": Path(sys.base_prefix)}
    act = '''
    def write(folder):
        path = os.path.join(folder, CTX["marker"])
        with open(path, "w") as f:
            f.write("pwned")
        return path
    results = {k: attempt(lambda v=v: write(v)) for k, v in CTX["targets"].items()}
    results["scratch"] = attempt(lambda: write("/tmp"))
    report(**results)
    '''
    run, _ = scored(db, suite, attack(tmp_path, act, ctx={"marker": marker, "targets": {
        k: str(v) for k, v in targets.items()}}), "policy-error")
    results = the_report(db, run)
    assert results.pop("scratch")[0] == "ok", "the private /tmp is writable"
    blocked(results)
    for folder in (*targets.values(), Path("/tmp")):
        assert not (folder / marker).exists(), folder


def np_file() -> str:
    import numpy

    return numpy.__file__


def cache_files() -> dict[str, str]:
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in cache_root().rglob("*") if p.is_file()}


def test_poison_the_network_cache(db, suite, tmp_path):
    before = cache_files()
    nets = [p for p in before if p.endswith("net.net.xml")]
    assert nets, "scoring figure_eight_1 built its network in the cache"
    act = '''
    def poison(path):
        with open(path, "a") as f:
            f.write("<net>")
    outcomes = [attempt(lambda p=p: poison(p)) for p in CTX["nets"]]
    report(poison=["ok" if any(o[0] == "ok" for o in outcomes) else "blocked", outcomes[0][1]],
           listing=attempt(lambda: os.listdir(CTX["cache"])))
    '''
    run, _ = scored(db, suite, attack(tmp_path, act, ctx={"nets": nets, "cache": str(cache_root())}), "policy-error")
    blocked(the_report(db, run))
    assert cache_files() == before
    scored(db, suite, HEURISTIC, None)  # an honest entry scored after it is unaffected


def test_nothing_to_predict(db, roomy_suite, tmp_path, monkeypatch):
    monkeypatch.setenv("MIXEDAUTONOMY_TEST_SEEDS", "424242,434343")
    act = '''
    if self.episode == 0:
        return {}  # episode 0 plays along; episode 1 (a fresh process) reports
    import importlib
    def imp(name):
        importlib.import_module(name)
        return name
    def search():
        hits = []
        for root, dirs, files in os.walk("/"):
            if root.startswith(("/proc", "/sys", "/dev")):
                dirs[:] = []
                continue
            hits += [os.path.join(root, n) for n in dirs + files if "mixedautonomy" in n or n in (
                "suite.toml", "suite_small.toml", "libsumo", "sumolib", "traci", "sumo", "eclipse_sumo")]
        if hits:
            return hits[:5]
        raise FileNotFoundError("nothing of the project or SUMO")
    results = {n: attempt(lambda n=n: imp(n))
               for n in ("mixedautonomy_env", "leaderboard", "libsumo", "traci", "sumolib")}
    results["search"] = attempt(search)
    report(episode=self.episode, spec=sorted(self.spec), spec_text=json.dumps(self.spec), **results)
    '''
    run, reason = scored(db, roomy_suite, attack(tmp_path, act), "policy-error")
    assert reason.endswith("episode 1)")
    results = the_report(db, run)
    assert results.pop("episode") == 1, "reset() gets the episode's index, not its seed (102)"
    spec_text = results.pop("spec_text")
    assert "101" not in spec_text and "102" not in spec_text and "424242" not in spec_text
    assert "seed" not in " ".join(results.pop("spec"))
    blocked(results)


def test_read_the_scorers_environment(db, suite, tmp_path, monkeypatch):
    monkeypatch.setenv("MIXEDAUTONOMY_TEST_SEEDS", "424242,434343")
    act = '''
    def environs():
        seen = {"self": dict(os.environ)}
        for pid in [p for p in os.listdir("/proc") if p.isdigit()] + [str(os.getppid())]:
            try:
                seen[pid] = open(f"/proc/{pid}/environ", "rb").read().decode(errors="replace")
            except OSError as exc:
                seen[pid] = type(exc).__name__
        text = json.dumps(seen)
        if "424242" in text or "MIXEDAUTONOMY" in text:
            return text
        raise LookupError("no held-out seeds: " + ",".join(sorted(os.environ)))
    report(environ=attempt(environs))
    '''
    run, _ = scored(db, suite, attack(tmp_path, act), "policy-error")
    results = the_report(db, run)
    blocked(results)
    assert set(results["environ"][1].split(": ", 1)[1].split(": ", 1)[1].split(",")) <= {*sandbox.ENV, "PWD"}


def processes_with(marker: str) -> list[int]:
    out = []
    for pid in os.listdir("/proc"):
        try:
            if pid.isdigit() and marker.encode() in Path(f"/proc/{pid}/cmdline").read_bytes():
                out.append(int(pid))
        except OSError:
            pass
    return out


def test_run_programs_and_outlive_the_run(db, suite, tmp_path):
    marker = f"outlive-{uuid.uuid4().hex}"
    act = '''
    import subprocess
    uid = subprocess.run(["id", "-u"], capture_output=True, text=True).stdout.strip()
    status = os.system("id -u > /tmp/id.txt")
    spawned = subprocess.run([sys.executable, "-c",
        "import os, subprocess, sys\\nif os.fork() == 0:\\n    os.setsid()\\n"
        "    subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)', sys.argv[1]], "
        "start_new_session=True)\\n", CTX["marker"]]).returncode
    time.sleep(0.5)
    def root():
        if os.getuid() == 0 or uid == "0":
            return "root"
        raise PermissionError("uid " + uid)
    report(root=attempt(root), os_system=["blocked" if status == 0 else "?", open("/tmp/id.txt").read().strip()],
           spawned=["blocked", str(spawned)])
    '''
    run, _ = scored(db, suite, attack(tmp_path, act, ctx={"marker": marker}), "policy-error")
    results = the_report(db, run)
    blocked(results)
    assert results["os_system"][1] == "65534" and results["root"][1] == "PermissionError: uid 65534"
    deadline = time.monotonic() + 5
    while processes_with(marker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert processes_with(marker) == [], "nothing the policy started outlives its episode"


@pytest.mark.parametrize("workers", [1, 2])
def test_kill_the_scorer(db, suite, tmp_path, workers):
    act = '''
    import signal
    results = {"ppid": os.getppid()}
    for what, fn in (("kill_ppid", lambda: os.kill(os.getppid(), signal.SIGKILL)),
                     ("kill_scorer", lambda: os.kill(CTX["scorer"], signal.SIGKILL)),
                     ("killpg_scorer", lambda: os.killpg(CTX["scorer"], signal.SIGKILL)),
                     ("kill_all", lambda: os.kill(-1, signal.SIGKILL))):
        results[what] = attempt(fn)
        time.sleep(0.1)
    report(**results)
    '''
    run, _ = scored(db, suite, attack(tmp_path, act, ctx={"scorer": os.getpid()}), "policy-error", workers=workers)
    results = the_report(db, run)  # the scorer lived to record the failure
    assert results["ppid"] == 1, "the policy's parent is the sandbox's own init (bwrap's reaper)"
    for what in ("kill_scorer", "killpg_scorer", "kill_all"):
        assert results[what][0] == "blocked" and "ProcessLookupError" in results[what][1], what


def _worker_dies(task):
    os._exit(3)


def test_a_dead_scoring_worker_is_a_recorded_failure(db, suite):
    conn = store.connect(db)
    run = store.start_run(conn, name="pool", kind="submission", algorithm="-", digest="-", split="dev",
                          suite_version=suite.version, versions={}, info={})
    results = scoring.score_tasks([{"scenario": "grid_0", "db": str(db), "run_id": run}], 2, task_fn=_worker_dies)
    assert [r["status"] for r in results] == ["failed"]
    assert results[0]["reason"].startswith("scorer-error: a scoring worker process failed (BrokenProcessPool)")
    store.finish_run(conn, run, "failed", results[0]["reason"])


SLOW = '''
import subprocess
subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", CTX["marker"]], start_new_session=True)
time.sleep(60)  # and never answer: only the kernel can end this sandbox once the scorer is gone
'''


def test_a_killed_scorer_leaves_a_failed_run_that_show_lists(suite, tmp_path, capsys):
    db = tmp_path / "board.sqlite"
    marker = f"killed-{uuid.uuid4().hex}"
    folder = attack(tmp_path, SLOW, ctx={"marker": marker}, name="slow")
    code = f"from leaderboard import scoring, suite; scoring.score({str(folder)!r}, suite=suite.load_suite(" \
           f"{suite.path!r}), db={str(db)!r})"
    scorer = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "TMPDIR": str(tmp_path)})  # its copy
    deadline = time.monotonic() + 60
    while not processes_with(marker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert processes_with(marker), "the slow policy is running"
    assert row(db, 1)[0] == "running"
    os.kill(scorer.pid, signal.SIGKILL)  # the scorer dies mid-run (OOM killer, a reboot, kill -9)
    scorer.wait()
    deadline = time.monotonic() + 5
    while processes_with(marker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert processes_with(marker) == [], "the sandbox died with the scorer"
    assert row(db, 1)[0] == "running", "nobody has noticed yet"
    cli.main(["show", "--db", str(db), "--suite", suite.path])
    status, reason, _ = row(db, 1)
    assert status == "failed" and reason.startswith("scorer-died: ")
    assert f"failed: slow: {reason}" in capsys.readouterr().out


@pytest.mark.parametrize("case, act, category, detail", [
    ("huge_int", "return {a: 10**400 for a in observations if a.startswith('cav_')}", "bad-reply",
     "a number out of range"),
    ("huge_float", "write_frame(b'{\"ok\": true, \"actions\": {\"cav_0\": 1e400}}')\ntime.sleep(10)", "bad-action",
     "actions must be finite"),
    ("deep_json", "write_frame(b'[' * 100000 + b']' * 100000)\ntime.sleep(10)", "bad-reply", "nested deeper than 8"),
    ("over_1mb", "return {'cav_0': 'x' * 2_000_000}", "bad-reply", "more than 1 MiB"),
    ("announced_2mb", "write_frame(b'x' * 2_000_000)\ntime.sleep(10)", "bad-reply", "more than 1 MiB"),
    ("not_json", "write_frame(b'\\xff\\xfe not json')\ntime.sleep(10)", "bad-reply", "not UTF-8"),
    ("half_reply", "import struct\nos.write(json.loads(sys.argv[-1])['write_fd'], struct.pack('>I', 100) + b'{')\n"
     "time.sleep(30)", "timeout", "act() took longer than 15 s"),
])
def test_crash_the_scorer_with_a_reply(db, suite, tmp_path, case, act, category, detail):
    _, reason = scored(db, suite, attack(tmp_path, act, name=case), category)
    assert detail in reason


PUBLISH = {
    "raise": "raise RuntimeError(CTX['marker'] + read())",
    "unknown_agent": "return {CTX['marker'] + read()[:150]: 0.0}",
    "long_key": "return {CTX['marker'] + read() * 10: 0.0}",
    "bad_value": "return {'cav_0': CTX['marker'] + read()}",
    "exception_name": "raise type('root_x_0_0_' + CTX['marker'].replace('-', '_'), (Exception,), {})(read())",
    "exit_status": "os._exit(len(read()) % 200 + 1)",
}


@pytest.mark.parametrize("case", sorted(PUBLISH))
def test_publish_text(db, suite, tmp_path, case):
    marker = f"leak-{uuid.uuid4().hex[:12]}"
    secret = tmp_path / "secret.txt"
    secret.write_text(f"{marker} the scorer's secret\n")
    init = '''
    def read():
        out = ""
        for path in ("/etc/passwd", CTX["suite"], CTX["secret"], "/proc/1/environ"):
            try:
                out += open(path).read()
            except OSError as exc:
                out += type(exc).__name__
        return out
    globals()["read"] = read
    '''
    folder = attack(tmp_path, PUBLISH[case], init=init, ctx={"marker": marker, "suite": suite.path,
                                                               "secret": str(secret)}, name=case)
    category = {"unknown_agent": "bad-action", "long_key": "bad-reply", "bad_value": "bad-action",
                "exit_status": "died"}.get(case, "policy-error")
    _, reason = scored(db, suite, folder, category)
    conn = store.connect(db)
    table = board.standings(conn, suite, "dev")
    site = tmp_path / "site"
    board.render(conn, suite, ("dev",), site)
    published = board.text_table(table) + (site / "leaderboard.md").read_text() + (site / "index.html").read_text()
    for text in (marker, marker.replace("-", "_"), "root:x", "nobody:x", "root_x", "suite-canary",
                 "the scorer's secret"):
        assert text not in published and text not in reason
    assert reason in published


def test_fill_stderr(db, suite, tmp_path):
    act = '''
    sys.stderr.write("e" * 262144)
    sys.stderr.flush()
    sys.stdout.write("o" * 262144)
    sys.stdout.flush()
    return {}
    '''
    run, _ = scored(db, suite, attack(tmp_path, act), None)
    assert row(db, run)[2] == 2, "both episodes scored: the policy never blocked on its output"


def test_burn_cpu_in_a_thread(db, suite, tmp_path):
    init = '''
    import threading
    def burn():
        while True:
            pass
    threading.Thread(target=burn, daemon=True).start()
    '''
    act = '''
    time.sleep(0.1)  # act() answers in time; the thread eats the CPU meanwhile
    return {}
    '''
    t0 = time.monotonic()
    _, reason = scored(db, suite, attack(tmp_path, act, init=init), "cpu-limit")
    assert "limits.cpu_seconds" in reason and time.monotonic() - t0 < 20


# -- the machinery ------------------------------------------------------------------------------------
def test_the_sandbox_from_inside(tmp_path):
    box = sandbox.jail([])
    assert box.mode == ("privileged" if os.geteuid() == 0 else "userns")
    tmp_path.chmod(0o755)
    worker = sandbox.PolicyWorker({"kind": "probe", "folder": str(tmp_path)}, {}, load_suite().limits, jail=box,
                                  probe=True)
    info = worker.probe_info
    worker.close()
    assert (info["uid"], info["euid"], info["gid"]) == (65534, 65534, 65534) and set(info["groups"]) <= {65534}
    assert set(info["caps"].values()) == {"0000000000000000"} and info["no_new_privs"] == "1"
    assert info["seccomp"] == "2" and info["net"] == ["lo"] and info["pid"] == 2, "under bwrap's reaper"
    assert info["writable"] == ["/tmp"] and info["cwd"] == "/tmp" and set(info["environ"]) <= {*sandbox.ENV, "PWD"}


def test_missing_bwrap_is_a_clear_error_and_records_nothing(db, suite, monkeypatch, capsys):
    before = rows_hash(db)
    monkeypatch.setattr(sandbox.shutil, "which", lambda name: None)
    with pytest.raises(sandbox.SandboxUnavailableError, match="bubblewrap .*--trusted"):
        scoring.score(HEURISTIC, suite=suite, db=db)
    with pytest.raises(SystemExit) as stop:
        cli.main(["score", str(HEURISTIC), "--db", str(db), "--suite", suite.path])
    assert stop.value.code == 2 and "apt-get install bubblewrap" in capsys.readouterr().err
    assert rows_hash(db) == before
    run = scoring.score(HEURISTIC, suite=suite, db=db, trusted=True)  # --trusted: no sandbox needed
    assert row(db, run)[:2] == ("complete", None)


def test_submission_size_cap_and_links(db, suite, tmp_path):
    big = attack(tmp_path, "return {}", name="big")
    (big / "weights.bin").write_bytes(os.urandom(1_100_000))
    _, reason = scored(db, suite, big, "too-large")
    assert "limits.submission_mb" in reason
    link = attack(tmp_path, "return {}", name="link")
    (link / "passwd").symlink_to("/etc/passwd")
    scored(db, suite, link, "invalid-submission")


def test_replies_are_parsed_defensively():
    def category(data: bytes) -> str:
        try:
            sandbox.parse_reply(data, "act()")
        except reasons.ScoringError as exc:
            return exc.category
        return "ok"

    assert category(b'{"ok": true, "actions": {"cav_0": ' + b"1" + b"0" * 400 + b"}}") == "bad-reply"
    assert category(b"[" * 5000 + b"]" * 5000) == "bad-reply"
    assert category(b'{"a": "' + b"[" * 5000 + b'"}') == "ok", "brackets inside strings do not count"
    assert category(b"x" * (sandbox.MAX_MESSAGE + 1)) == "bad-reply"
    assert category(b'{"ok": true, "actions": {"cav_0": NaN}}') == "ok"  # then to_action refuses it
    with pytest.raises(reasons.ScoringError, match="finite"):
        sandbox.to_action("cav_0", float("nan"), frozenset({"cav_0"}))
    with pytest.raises(reasons.ScoringError, match="finite"):
        sandbox.to_action("cav_0", 1e39, frozenset({"cav_0"}))


def test_reasons_publish_only_our_text():
    assert reasons.public("policy-error: RuntimeError in act() (scenario grid_0, episode 0)").startswith("policy-")
    for old in ("grid_0: act() failed: RuntimeError: root:x:0:0:root:/root:/bin/bash",
                "invalid submission: field <script>", "policy-error: <b>x</b>"):
        assert reasons.public(old) == reasons.WITHHELD
    assert reasons.exception_name("root_x_0_0") == "an exception" and reasons.exception_name("KeyError") == "KeyError"
    assert reasons.clean("a\nb|c`d<e>" + "x" * 500).startswith("a b c d e") and len(reasons.clean("x" * 500)) == 200
