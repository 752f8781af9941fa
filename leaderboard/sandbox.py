"""The sandbox: a submission's policy runs in a bubblewrap jail, one fresh process per episode.

The scorer (trusted: it owns the envs, SUMO, the seeds and the database) starts
``leaderboard/policy_host.py`` for every episode inside ``bwrap`` (bubblewrap, the tool Flatpak runs
on) and talks to it over two pipes, a length-prefixed JSON message per call. The jail (see
:meth:`Jail.arguments` for the exact argument list):

* its own pid, network (loopback only), IPC, UTS and mount namespaces, and cgroup namespace where
  the kernel has one; a new session. The namespace's init is bwrap's reaper: when the host exits,
  or bwrap dies (with the scorer: ``--die-with-parent``, or killed by it), the kernel kills every
  process the policy started: nothing outlives the episode;
* the unprivileged sandbox user 65534 (nobody) with no capabilities, not even in the bounding set,
  and ``no_new_privs``. A root scorer runs bwrap privileged (no user namespace), keeping only
  CAP_SETUID/SETGID/SETPCAP for the host, which drops them, the bounding set and root before any
  submitted code runs, so the policy is uid 65534 for the kernel too. A normal-user scorer runs bwrap
  in a new user namespace (``--unshare-user --uid 65534 --disable-userns``);
* a seccomp filter (:mod:`leaderboard.seccomp`) refusing setns, unshare, namespace clones, mount,
  ptrace and friends;
* a file system of its own: read-only system libraries, the interpreter (its site-packages hidden),
  numpy and torch with their dependencies (nothing else of the venv: not this project's packages, not
  SUMO), the policy host, a read-only copy of the submission at ``/submission``, a private size-capped
  tmpfs at ``/tmp`` (home and working folder), its own ``/proc`` and a minimal ``/dev``; a synthetic
  ``/etc/passwd``. Not the scorer's files, the database, the network cache or other processes;
* an empty environment (HOME, TMPDIR, PATH, LANG and thread counts only; not the scorer's);
* hard resource limits set by the host before the policy loads: address space, CPU time per episode
  (SIGXCPU, then SIGKILL), processes, file size, open files, no core dumps.

Every call has a wall-time limit; every reply is read with a size cap (1 MiB) and parsed defensively
(depth, number range, types; :mod:`leaderboard.replies`). A failure becomes a
:class:`leaderboard.reasons.ScoringError`: a fixed category with a detail the scorer writes, the raw
text kept for the operator's log. ``trusted``
(references, ``pz-leaderboard score --trusted``) runs the same host without the jail, with the
scorer's Python path (the expert reference imports this project), under the same limits.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata as md
import json
import os
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import sysconfig
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from leaderboard import seccomp
from leaderboard.reasons import ScoringError, exception_name
from leaderboard.replies import MAX_MESSAGE, parse_reply, to_action

SANDBOX_UID = 65534
OUTPUT_TAIL = 8192  # bytes of the policy's stdout/stderr kept for the operator log
HOST = Path(__file__).resolve().with_name("policy_host.py")
INSIDE_HOST, INSIDE_SITE, INSIDE_SUBMISSION = "/sandbox/policy_host.py", "/sandbox/site", "/submission"
ALLOWED_DISTRIBUTIONS = ("numpy", "torch")  # and their dependencies
PROJECT_PACKAGES = frozenset({"mixedautonomy_env", "agents", "leaderboard", "benchmarks"})
PASSWD = "nobody:x:65534:65534:nobody:/tmp:/usr/sbin/nologin\n"
GROUP = "nogroup:x:65534:\n"
ENV = {"HOME": "/tmp", "TMPDIR": "/tmp", "PATH": "/usr/bin:/bin", "LANG": "C.UTF-8", "OMP_NUM_THREADS": "1",
       "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


class SandboxUnavailableError(RuntimeError):
    """bwrap is missing or cannot build the jail here; the message says what to do."""


# -- the jail -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Jail:
    """How to start the policy host in bubblewrap. ``mode``: "privileged" (a root scorer: no user
    namespace, the host drops to uid 65534 itself) or "userns" (a new user namespace, uid 65534)."""

    bwrap: str
    mode: str

    def arguments(self, submission: str | Path, limits: Any, fds: dict[str, int]) -> list[str]:
        """bwrap's options (the command follows them); ``fds`` names the descriptors of the data files."""
        if self.mode == "privileged":
            ns = ["--unshare-pid", "--unshare-net", "--unshare-ipc", "--unshare-uts", "--unshare-cgroup-try",
                  "--cap-drop", "ALL", "--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID",
                  "--cap-add", "CAP_SETPCAP"]
        else:
            ns = ["--unshare-all", "--unshare-user", "--disable-userns", "--uid", str(SANDBOX_UID),
                  "--gid", str(SANDBOX_UID), "--cap-drop", "ALL"]
        # bwrap's own reaper is the pid namespace's init (root in the privileged jail): it dies with
        # bwrap, which dies with the scorer (--die-with-parent), and it exits when the host does; either
        # way the kernel then kills every process left in the namespace
        args = [*ns, "--new-session", "--die-with-parent", "--hostname", "sandbox", "--clearenv"]
        for key, value in ENV.items():
            args += ["--setenv", key, value]
        binds, masks = view()
        made: set[str] = set()
        for src, dest in binds:
            if src.startswith("@"):
                args += ["--symlink", src[1:], dest]
                continue
            for parent in reversed(Path(dest).parents[:-1]):  # traversable by the sandbox user
                if str(parent) not in made and not _inside(str(parent), [d for _, d in binds]):
                    made.add(str(parent))
                    args += ["--perms", "0755", "--dir", str(parent)]
            args += ["--ro-bind", src, dest]
        for path in masks:
            args += ["--tmpfs", path, "--remount-ro", path]
        for folder in ("/etc", "/sandbox", INSIDE_SITE):
            args += ["--perms", "0755", "--dir", folder]
        args += ["--perms", "0644", "--ro-bind-data", str(fds["passwd"]), "/etc/passwd",
                 "--perms", "0644", "--ro-bind-data", str(fds["group"]), "/etc/group",
                 "--ro-bind-try", "/etc/ld.so.cache", "/etc/ld.so.cache", "--ro-bind", str(HOST), INSIDE_HOST]
        for name, src in site_entries():
            args += ["--ro-bind", src, f"{INSIDE_SITE}/{name}"]
        args += ["--ro-bind", str(submission), INSIDE_SUBMISSION, "--proc", "/proc", "--dev", "/dev",
                 "--perms", "1777", "--size", str(int(limits.scratch_mb) << 20), "--tmpfs", "/tmp", "--chdir", "/tmp"]
        args += ["--remount-ro", "/dev", "--remount-ro", "/"]  # only /tmp is writable (and /dev/null & co)
        if "seccomp" in fds:
            args += ["--seccomp", str(fds["seccomp"])]
        return args

    @staticmethod
    def command(host_cfg: dict) -> list[str]:
        """The command bwrap runs: the interpreter, isolated (-I: no environment, no user site; -S: no
        site-packages; -B: no bytecode written), on the policy host."""
        return [python(), "-I", "-S", "-B", INSIDE_HOST, json.dumps(host_cfg)]


def python() -> str:
    """The real interpreter behind the venv (the jail has no venv)."""
    return os.path.realpath(sys.executable)


_SYSTEM = ("/usr/bin", "/usr/sbin", "/usr/lib", "/usr/lib32", "/usr/lib64", "/usr/libx32")
_TOP = ("/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32")


@functools.lru_cache(maxsize=1)
def view() -> tuple[tuple[tuple[str, str], ...], tuple[str, ...]]:
    """(binds, masks): read-only system folders and the interpreter's prefix ("@target" = a symlink),
    and the package folders inside them hidden under empty tmpfs."""
    binds: list[tuple[str, str]] = []
    for path in (*_SYSTEM, *_TOP):
        if os.path.islink(path):
            binds.append(("@@" + os.readlink(path), path))
        elif os.path.isdir(path):
            binds.append((path, path))
    prefix = os.path.realpath(sys.base_prefix)
    if not _inside(python(), [b for b, _ in binds]):
        binds.append((prefix, prefix))
    roots = [b for b, _ in binds if not b.startswith("@")]
    ver = f"{sys.version_info.major}.{sys.version_info.minor}"
    candidates = {sysconfig.get_paths(vars={"base": prefix, "platbase": prefix})[k] for k in ("purelib", "platlib")}
    candidates |= {"/usr/lib/python3/dist-packages", f"/usr/lib/python{ver}/dist-packages",
                   f"/usr/lib/python{ver}/site-packages", f"/usr/local/lib/python{ver}/dist-packages",
                   f"/usr/local/lib/python{ver}/site-packages", *_site_dirs()}
    masks = sorted(os.path.realpath(c) for c in candidates
                   if os.path.isdir(c) and _inside(os.path.realpath(c), roots))
    return tuple((s[1:] if s.startswith("@@") else s, d) for s, d in binds), tuple(masks)


def _site_dirs() -> list[str]:
    import site

    return [*site.getsitepackages(), site.getusersitepackages()]


def _inside(path: str, roots: list[str]) -> bool:
    return any(path == r or path.startswith(r.rstrip("/") + "/") for r in roots)


@functools.lru_cache(maxsize=1)
def site_entries() -> tuple[tuple[str, str], ...]:
    """(name, host path) of every top-level entry of numpy, torch and their dependencies."""
    entries: dict[str, str] = {}
    todo, seen = list(ALLOWED_DISTRIBUTIONS), set()
    while todo:
        name = todo.pop()
        key = re.sub(r"[-_.]+", "-", name).lower()
        if key in seen:
            continue
        seen.add(key)
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            continue
        for req in dist.requires or []:
            spec, _, marker = req.partition(";")
            if "extra" not in marker and (m := re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", spec.strip())):
                todo.append(m.group(0))
        for file in dist.files or []:
            parts = Path(str(file)).parts
            if not parts or parts[0] in ("..", "__pycache__") or parts[0].endswith(".pth"):
                continue
            top = parts[0]
            if top in PROJECT_PACKAGES or top.startswith("__editable__"):
                continue
            src = Path(str(dist.locate_file(top)))
            if top not in entries and src.exists():
                entries[top] = str(src.resolve())
    return tuple(sorted(entries.items()))


def exposed(paths: list[str | Path]) -> list[str]:
    """Those of ``paths`` (the scorer's private files) that the jail would show."""
    binds, masks = view()
    roots = [s for s, _ in binds if not s.startswith("@") and "/" in s and os.path.isabs(s)]
    roots += [src for _, src in site_entries()]
    out = []
    for p in paths:
        real = os.path.realpath(p)
        if _inside(real, roots) and not _inside(real, list(masks)):
            out.append(str(p))
    return out


_available: dict[str, Jail] = {}


def jail(private: list[str | Path] = ()) -> Jail:
    """The working jail (probed once per process), or :class:`SandboxUnavailableError` saying why."""
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        raise SandboxUnavailableError(
            "bubblewrap (bwrap) is not installed: the scorer runs submissions in it. Install it "
            "(Debian/Ubuntu: apt-get install bubblewrap), or pass --trusted to score a submission you trust "
            "without a sandbox")
    shown = exposed(list(private))
    if shown:
        raise SandboxUnavailableError(f"the sandbox would show the scorer's private files {shown}: keep the database, "
                                 "the network cache and the project outside the system folders and the interpreter")
    if bwrap in _available:
        return _available[bwrap]
    modes = ("privileged", "userns") if os.geteuid() == 0 else ("userns",)
    errors = []
    for mode in modes:
        candidate = Jail(bwrap, mode)
        problem = _probe(candidate)
        if problem is None:
            _available[bwrap] = candidate
            return candidate
        errors.append(f"{mode}: {problem}")
    hint = ("unprivileged user namespaces may be disabled (sysctl kernel.unprivileged_userns_clone=1 or "
            "user.max_user_namespaces > 0)" if os.geteuid() else "the container may lack CAP_SYS_ADMIN")
    raise SandboxUnavailableError("bwrap cannot build the scoring sandbox here (" + "; ".join(errors) + f"); {hint}. "
                             "Pass --trusted to score a submission you trust without a sandbox")


def _probe(candidate: Jail) -> str | None:
    """None if the jail starts and looks right from inside, else what went wrong."""
    from leaderboard.suite import Limits

    with tempfile.TemporaryDirectory(prefix="lb-probe-") as tmp:
        os.chmod(tmp, 0o755)
        try:
            worker = PolicyWorker({"kind": "probe", "folder": tmp}, {}, Limits(cpu_seconds=30.0), jail=candidate,
                                  probe=True)
        except ScoringError as exc:
            return f"{exc}: {exc.raw[-600:]}{worker_output(exc)}"
        info = worker.probe_info
        worker.close()
    caps = info.get("caps") or {}
    wrong = []
    if info.get("uid") != SANDBOX_UID or info.get("euid") != SANDBOX_UID:
        wrong.append(f"uid {info.get('uid')}")
    if any(int(v or "0", 16) for v in caps.values()) or len(caps) != 5:
        wrong.append(f"capabilities {caps}")
    if info.get("no_new_privs") != "1":
        wrong.append("no_new_privs unset")
    if seccomp.program() is not None and info.get("seccomp") != "2":
        wrong.append("no seccomp filter")
    if info.get("net") != ["lo"]:
        wrong.append(f"network interfaces {info.get('net')}")
    if not set(info.get("environ") or []) <= {*ENV, "PWD"}:
        wrong.append("environment not cleared")
    if not info.get("numpy"):
        wrong.append("numpy not importable")
    if info.get("writable") != ["/tmp"]:
        wrong.append(f"writable folders {info.get('writable')}")
    return ", ".join(wrong) or None


def worker_output(exc: ScoringError) -> str:
    out = getattr(exc, "output", "")
    return f" (output: {out[-600:]})" if out else ""


# -- the worker -----------------------------------------------------------------------------------
class _Drain(threading.Thread):
    """Reads the policy's stdout and stderr so that it never blocks on them; keeps the tail."""

    def __init__(self, fd: int) -> None:
        super().__init__(daemon=True)
        self.fd, self.tail, self.total = fd, deque(), 0
        self._kept = 0
        self._lock = threading.Lock()

    def run(self) -> None:
        try:
            while chunk := os.read(self.fd, 65536):
                with self._lock:
                    self.total += len(chunk)
                    self.tail.append(chunk)
                    self._kept += len(chunk)
                    while self._kept - len(self.tail[0]) >= OUTPUT_TAIL:
                        self._kept -= len(self.tail.popleft())
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                os.close(self.fd)

    def text(self) -> str:
        self.join(timeout=1.0)
        with self._lock:
            data, total = b"".join(self.tail)[-OUTPUT_TAIL:], self.total
        note = f"[{total} bytes in all, the last {len(data)} here]\n" if total > len(data) else ""
        return note + data.decode(errors="replace")


def _memfd(name: str, data: bytes) -> int:
    fd = os.memfd_create(name, 0)
    os.write(fd, data)
    os.lseek(fd, 0, os.SEEK_SET)
    return fd


class PolicyWorker:
    """The scorer's side of one policy process (one episode): start it, call it, stop it."""

    def __init__(self, payload: dict[str, Any], spec: dict[str, Any], limits: Any, *, jail: Jail | None,
                 probe: bool = False) -> None:
        self.limits = limits
        self.wants_state = False
        self.agents = frozenset(spec.get("agents", ()))
        self._proc: subprocess.Popen | None = None
        self._status: int | None = None
        self._scratch: str | None = None
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        out_r, out_w = os.pipe()
        cfg = {"read_fd": to_child_r, "write_fd": from_child_w, "probe": probe, "sandboxed": jail is not None,
               "drop_to": SANDBOX_UID if jail is not None and jail.mode == "privileged" else None,
               "path": [INSIDE_SITE] if jail is not None else [],
               "limits": {"memory_mb": limits.memory_mb, "cpu_seconds": limits.cpu_seconds,
                          "processes": limits.processes if jail is not None else None,  # per uid: jail only
                          "file_mb": limits.scratch_mb}}
        extra: list[int] = []
        try:
            if jail is not None:
                fds = {"passwd": _memfd("passwd", PASSWD.encode()), "group": _memfd("group", GROUP.encode())}
                program = seccomp.program()
                if program is not None:
                    fds["seccomp"] = _memfd("seccomp", program)
                extra += fds.values()
                args = jail.arguments(payload["folder"], limits, fds)
                fds["args"] = _memfd("args", b"".join(a.encode() + b"\0" for a in args))
                extra.append(fds["args"])
                argv = [jail.bwrap, "--args", str(fds["args"]), "--", *jail.command(cfg)]
                env, cwd = {"PATH": "/usr/bin:/bin"}, "/"
                folder = INSIDE_SUBMISSION
            else:
                self._scratch = tempfile.mkdtemp(prefix="lb-trusted-")
                env = {**ENV, "HOME": self._scratch, "TMPDIR": self._scratch,
                       "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
                argv, cwd, folder = [sys.executable, "-B", str(HOST), json.dumps(cfg)], self._scratch, payload["folder"]
            try:
                self._proc = subprocess.Popen(argv, pass_fds=(to_child_r, from_child_w, *extra), env=env, cwd=cwd,
                                              stdin=subprocess.DEVNULL, stdout=out_w, stderr=out_w,
                                              start_new_session=True)
            except OSError as exc:
                raise ScoringError("sandbox", "the policy process could not be started", repr(exc)) from exc
        finally:
            for fd in (to_child_r, from_child_w, out_w, *extra):
                os.close(fd)
            if self._proc is None:
                for fd in (to_child_w, from_child_r, out_r):
                    os.close(fd)
                self._cleanup_scratch()
        self._w, self._r = to_child_w, from_child_r
        os.set_blocking(self._w, False)
        os.set_blocking(self._r, False)
        self._drain = _Drain(out_r)
        self._drain.start()
        try:
            if probe:
                self.probe_info = self._receive(time.monotonic() + 60.0, "the sandbox probe", 60.0)
                return
            msg = {"cmd": "init", **payload, "folder": folder, "spec": spec}
            reply = self._call(msg, limits.startup_seconds, "make_policy()", "limits.startup_seconds")
            self.wants_state = reply.get("wants_state") is True
        except BaseException:
            self.close()
            raise

    # calls
    def reset(self, episode: int) -> None:
        self._call({"cmd": "reset", "episode": int(episode)}, self.limits.step_seconds, "reset()")

    def act(self, obs: dict[str, np.ndarray], present: dict[str, bool], state: np.ndarray | None) -> dict[str, Any]:
        msg = {"cmd": "act", "obs": {a: o.tolist() for a, o in obs.items()}, "present": present,
               "state": state.tolist() if state is not None else None}
        actions = self._call(msg, self.limits.step_seconds, "act()").get("actions")
        try:
            if not isinstance(actions, dict):
                raise ScoringError("bad-action", "act() must return a dict of agent -> action",
                                   type(actions).__name__)
            return {agent: to_action(agent, value, self.agents) for agent, value in actions.items()}
        except ScoringError as failure:
            raise self._fail(failure) from None

    def _call(self, msg: dict, timeout: float, what: str, limit: str = "limits.step_seconds") -> dict:
        deadline = time.monotonic() + timeout
        data = json.dumps(msg).encode()
        self._send(struct.pack(">I", len(data)) + data, deadline, what, timeout, limit)
        reply = self._receive(deadline, what, timeout, limit)
        if reply.get("ok") is True:
            return reply
        if reply.get("ok") is False:
            raise self._policy_error(reply, what)
        raise self._fail(ScoringError("bad-reply", f"{what} answered a message without ok = true or false"))

    def _policy_error(self, reply: dict, what: str) -> ScoringError:
        name = reply.get("error")
        raw = f"{str(name)[:100]} in {what}: {str(reply.get('message', ''))[:4000]}"
        if name == "MemoryError":
            failure = ScoringError("memory-limit",
                                   f"MemoryError in {what} (limits.memory_mb = {self.limits.memory_mb})", raw)
        else:
            failure = ScoringError("policy-error", f"{exception_name(name)} in {what}", raw)
        return self._fail(failure)

    def _send(self, data: bytes, deadline: float, what: str, timeout: float, limit: str) -> None:
        view_ = memoryview(data)
        while view_:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([], [self._w], [], remaining)[1]:
                raise self._timeout(what, timeout, limit)
            try:
                view_ = view_[os.write(self._w, view_):]
            except BlockingIOError:
                continue
            except OSError as exc:  # EPIPE: the policy process is gone
                raise self._died(what) from exc

    def _receive(self, deadline: float, what: str, timeout: float, limit: str = "limits.step_seconds") -> dict:
        head = self._read(4, deadline, what, timeout, limit)
        (n,) = struct.unpack(">I", head)
        if n > MAX_MESSAGE:
            raise self._fail(ScoringError("bad-reply", f"{what} answered more than 1 MiB", f"{n} bytes announced"))
        try:
            return parse_reply(self._read(n, deadline, what, timeout, limit), what)
        except ScoringError as failure:
            if failure.category == "bad-reply":
                raise self._fail(failure) from None
            raise

    def _read(self, n: int, deadline: float, what: str, timeout: float, limit: str) -> bytes:
        chunks, got = [], 0
        while got < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([self._r], [], [], remaining)[0]:
                raise self._timeout(what, timeout, limit)
            try:
                chunk = os.read(self._r, min(n - got, 1 << 20))
            except BlockingIOError:
                continue
            except OSError as exc:
                raise self._died(what) from exc
            if not chunk:
                raise self._died(what)
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)

    # failures
    def _timeout(self, what: str, timeout: float, limit: str) -> ScoringError:
        self._kill()
        if self._status is not None and self._status in (128 + signal.SIGXCPU, -signal.SIGXCPU):
            return self._fail(self._cpu_failure(f"signal {self._status}"))
        return self._fail(ScoringError("timeout", f"{what} took longer than {timeout:g} s ({limit})"))

    def _cpu_failure(self, raw: str) -> ScoringError:
        return ScoringError("cpu-limit", f"the policy's processes used more than {self.limits.cpu_seconds:g} s of "
                                         "CPU time in one episode (limits.cpu_seconds)", raw)

    def _died(self, what: str) -> ScoringError:
        code = self._reap(2.0)
        if code is None:
            self._kill()
            return self._fail(ScoringError("bad-reply", f"the policy process closed its pipe during {what}"))
        signum = -code if code < 0 else code - 128 if code > 128 else 0
        if signum in (signal.SIGXCPU, signal.SIGKILL):
            # inside the jail only RLIMIT_CPU sends these (SIGXCPU at the limit, SIGKILL a second later
            # if the policy ignores it), the OOM killer, or the policy to itself (bwrap's reaper keeps
            # the host's CPU time from the scorer's wait4, so the status is what there is)
            return self._fail(self._cpu_failure(f"signal {signum}"))
        if code == 70:
            return self._fail(ScoringError("sandbox", "the sandbox user kept privileges: refused to run the policy"))
        output = self._drain.text()
        if code == 1 and what == "make_policy()" and output.startswith("bwrap: "):  # bwrap's own set-up failed
            return self._fail(ScoringError("sandbox", "bwrap could not build the sandbox", output[:2000]))
        # the status itself only goes to the log: a number the policy chooses is a channel too
        if signum:
            name = signal.Signals(signum).name if signum in signal.Signals._value2member_map_ else str(signum)
            return self._fail(ScoringError("died", f"the policy process was killed by a signal during {what}",
                                           f"signal {name}"))
        return self._fail(ScoringError("died", f"the policy process exited during {what}", f"exit status {code}"))

    def _fail(self, failure: ScoringError) -> ScoringError:
        self._kill()
        failure.output = self._drain.text() if hasattr(self, "_drain") else ""
        return failure

    # the process
    def _reap(self, timeout: float) -> int | None:
        if self._proc is None:
            return None
        if self._status is not None:
            return self._status
        deadline = time.monotonic() + timeout
        while True:
            try:
                pid, status = os.waitpid(self._proc.pid, os.WNOHANG)
            except ChildProcessError:
                self._status = self._proc.returncode if self._proc.returncode is not None else -1
                return self._status
            if pid:
                self._status = os.waitstatus_to_exitcode(status)
                self._proc.returncode = self._status
                return self._status
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.01)

    def _kill(self) -> None:
        if self._proc is not None and self._status is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self._proc.pid, signal.SIGKILL)
            self._reap(10.0)

    def close(self) -> None:
        """Stop the policy process (asking first) and everything it started."""
        if self._proc is not None and self._status is None:
            with contextlib.suppress(OSError):
                os.write(self._w, struct.pack(">I", 17) + b'{"cmd": "close"}\n')
            if self._reap(1.0) is None:
                self._kill()
        for fd in (getattr(self, "_w", None), getattr(self, "_r", None)):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._w = self._r = None
        if hasattr(self, "_drain"):
            self._drain.join(timeout=2.0)
        self._cleanup_scratch()

    def _cleanup_scratch(self) -> None:
        if self._scratch:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None
