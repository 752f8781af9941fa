"""The sandbox: a submission's policy runs in its own process, with limits, and talks JSON over pipes.

The trusted scorer starts ``python -m leaderboard.sandbox`` with an address-space limit (``RLIMIT_AS``),
a file-size limit, a scratch working folder as its home, and no network: the child moves itself into
a new, empty network namespace (as root) or, where that is not allowed, replaces the socket
constructors so any connection attempt fails. Every call has a wall-time limit; a child that raises,
hangs, dies or answers nonsense is stopped, and the scorer records why. Only JSON crosses the pipe
(never pickles), so a submission cannot run code in the scorer.

The policy interface (Python submissions): ``make_policy(spec) -> policy`` where ``policy.act(
observations, present, state=None) -> actions``; optional ``policy.reset(seed)`` and
``policy.wants_state = True``. ``observations`` maps agent -> float32 array, ``present`` agent -> bool,
``actions`` agent -> acceleration (m/s^2, CAVs) or 0/1 (lights). Exported programs (torch.export, from
``pz-export``) are wrapped into the same interface here, so no submitted Python runs for them.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import json
import os
import resource
import signal
import socket
import subprocess
import sys
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

MAX_MESSAGE = 1 << 20  # bytes
CLONE_NEWNET = 0x40000000


class SandboxError(RuntimeError):
    """The submission broke a rule (raised, hung, died, answered nonsense); the message says how."""


class PolicyWorker:
    """The parent side: one sandboxed policy for one scenario."""

    def __init__(self, init: dict[str, Any], scratch: Path, memory_mb: int, startup_seconds: float,
                 step_seconds: float) -> None:
        self.step_seconds = step_seconds
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        scratch.mkdir(parents=True, exist_ok=True)
        env = {"PATH": os.environ.get("PATH", ""), "HOME": str(scratch), "TMPDIR": str(scratch),
               "PYTHONPATH": os.pathsep.join(p for p in sys.path if p), "PYTHONDONTWRITEBYTECODE": "1",
               "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "leaderboard.sandbox", str(to_child_r), str(from_child_w)],
            pass_fds=(to_child_r, from_child_w), cwd=scratch, env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=_limits(memory_mb), start_new_session=True,
        )
        os.close(to_child_r)
        os.close(from_child_w)
        self._out, self._in = Connection(to_child_w, readable=False), Connection(from_child_r, writable=False)
        reply = self._call({"cmd": "init", **init}, startup_seconds, "starting the policy")
        self.wants_state = bool(reply.get("wants_state", False))

    def reset(self, seed: int) -> None:
        self._call({"cmd": "reset", "seed": int(seed)}, self.step_seconds, "reset()")

    def act(self, obs: dict[str, np.ndarray], present: dict[str, bool], state: np.ndarray | None) -> dict[str, Any]:
        msg = {"cmd": "act", "obs": {a: o.tolist() for a, o in obs.items()}, "present": present,
               "state": state.tolist() if state is not None else None}
        actions = self._call(msg, self.step_seconds, "act()").get("actions")
        if not isinstance(actions, dict):
            raise SandboxError(f"act() must return a dict of agent -> action, got {type(actions).__name__}")
        return {str(agent): _action(agent, value) for agent, value in actions.items()}

    def _call(self, msg: dict, timeout: float, what: str) -> dict:
        try:
            self._out.send_bytes(json.dumps(msg).encode())
            ready = self._in.poll(timeout)
        except (BrokenPipeError, OSError) as exc:
            raise SandboxError(f"the policy process died during {what}{self._exit_note()}") from exc
        if not ready:
            self.close()
            raise SandboxError(f"{what} took longer than {timeout:g} s (time limit)")
        try:
            reply = json.loads(self._in.recv_bytes(MAX_MESSAGE))
        except (EOFError, OSError) as exc:
            raise SandboxError(f"the policy process died during {what}{self._exit_note()}") from exc
        except ValueError as exc:
            raise SandboxError(f"{what} answered something that is not JSON: {exc}") from exc
        if not isinstance(reply, dict) or not reply.get("ok"):
            error = reply.get("error") if isinstance(reply, dict) else reply
            raise SandboxError(f"{what} failed: {error}")
        return reply

    def _exit_note(self) -> str:
        with contextlib.suppress(subprocess.TimeoutExpired):
            code = self._proc.wait(timeout=2)
            lines = self._proc.stderr.read().decode(errors="replace").strip().splitlines() if self._proc.stderr else []
            err = lines[-1:]
            cause = f"killed by signal {-code}" if code < 0 else f"exit code {code}"
            return f" ({cause}{': ' + err[0] if err else ''})"
        return ""

    def close(self) -> None:
        if self._proc.poll() is None:
            with contextlib.suppress(OSError):
                self._out.send_bytes(b'{"cmd": "close"}')
            try:
                self._proc.wait(timeout=1)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self._proc.pid, signal.SIGKILL)
                self._proc.wait()
        for conn in (self._out, self._in):
            with contextlib.suppress(OSError):
                conn.close()
        if self._proc.stderr:
            self._proc.stderr.close()


def _action(agent: str, value: Any) -> Any:
    """A JSON action -> what the env takes (float32 (1,) for CAVs, int for lights)."""
    if agent.startswith("tl_"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SandboxError(f"action for {agent} must be an integer 0 or 1, got {value!r}")
        return value
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return np.array([value], np.float32)
    if isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return np.array(value, np.float32)
    raise SandboxError(f"action for {agent} must be a number (m/s^2), got {value!r}")


def _limits(memory_mb: int):
    def apply() -> None:
        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        resource.setrlimit(resource.RLIMIT_FSIZE, (256 << 20, 256 << 20))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    return apply


# -- the child ------------------------------------------------------------------------------------
def isolate_network() -> str:
    """Leave the network: a new empty network namespace, else sockets that refuse to connect."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) == 0:
        return "network namespace"

    def refuse(*_args, **_kwargs):
        raise PermissionError("network access is disabled in the scoring sandbox")

    socket.socket = refuse  # type: ignore[assignment]
    socket.create_connection = refuse  # type: ignore[assignment]
    socket.socketpair = refuse  # type: ignore[assignment]
    return "socket guard"


class ExportedPolicy:
    """A torch.export program from pz-export behind the policy interface."""

    def __init__(self, path: Path, spec: dict) -> None:
        import torch

        self._torch = torch
        self._program = torch.export.load(str(path)).module()
        self._cav = [a for a in spec["agents"] if a.startswith("cav_")]
        self._tl = [a for a in spec["agents"] if a.startswith("tl_")]

    def act(self, observations, present, state=None):
        torch = self._torch
        cav = np.zeros((1, max(len(self._cav), 2), 9), np.float32)
        tl = np.zeros((1, max(len(self._tl), 2), 11), np.float32)
        for i, a in enumerate(self._cav):
            cav[0, i] = observations[a]
        for i, a in enumerate(self._tl):
            tl[0, i] = observations[a]
        with torch.no_grad():
            accel, switch = self._program(torch.from_numpy(cav), torch.from_numpy(tl))
        out = {a: float(accel[0, i]) for i, a in enumerate(self._cav)}
        out.update({a: int(switch[0, i]) for i, a in enumerate(self._tl)})
        return out


def _build(msg: dict):
    folder, spec = Path(msg["folder"]), msg["spec"]
    if msg["kind"] == "export":
        return ExportedPolicy(folder / msg["policies"][spec["family"]], spec)
    sys.path.insert(0, str(folder))
    module_name, func = msg["entry_point"].split(":")
    return getattr(importlib.import_module(module_name), func)(spec)


def _act(policy, msg: dict) -> dict:
    obs = {a: np.asarray(o, np.float32) for a, o in msg["obs"].items()}
    state = np.asarray(msg["state"], np.float32) if msg.get("state") is not None else None
    actions = policy.act(obs, msg["present"], state) if state is not None else policy.act(obs, msg["present"])
    return {"actions": {str(a): _jsonable(v) for a, v in dict(actions).items()}}


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def serve(read_fd: int, write_fd: int) -> None:
    """Child loop: build the policy, then answer reset/act until told to close."""
    inp, out = Connection(read_fd, writable=False), Connection(write_fd, readable=False)
    policy = None
    while True:
        try:
            msg = json.loads(inp.recv_bytes(MAX_MESSAGE))
        except EOFError:
            return
        cmd = msg.get("cmd")
        if cmd == "close":
            return
        try:
            if cmd == "init":
                isolation = isolate_network()
                policy = _build(msg)
                reply = {"wants_state": bool(getattr(policy, "wants_state", False)), "isolation": isolation}
            elif cmd == "reset":
                if hasattr(policy, "reset"):
                    policy.reset(msg["seed"])
                reply = {}
            else:
                reply = _act(policy, msg)
            out.send_bytes(json.dumps({"ok": True, **reply}, allow_nan=True).encode())
        except BaseException as exc:  # report everything; the scorer decides
            note = f"{type(exc).__name__}: {exc}"
            with contextlib.suppress(Exception):
                out.send_bytes(json.dumps({"ok": False, "error": note[:2000]}).encode())
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                return


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]))
