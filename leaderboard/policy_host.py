"""The policy host: the one program that runs inside the scoring sandbox, around a submission's policy.

It imports nothing of this project (the sandbox does not contain it): only the standard library
and, once the limits are in place, numpy (and torch for exported programs). The scorer starts it as
``python -I -S -B policy_host.py CONFIG`` (``CONFIG`` a JSON object: the two pipe descriptors, the
limits, the user to become and the folder of allowed packages). Before any submitted code runs it
sets its resource limits (hard limits, which the policy cannot raise again), and when started as
root by the privileged sandbox it drops every capability, including the bounding set, and becomes
the unprivileged sandbox user. Then it answers the scorer's messages, one per call:

    {"cmd": "init", "kind": ..., "folder": ..., "spec": {...}, ...}  -> {"ok": true, "wants_state": bool}
    {"cmd": "reset", "episode": INDEX}                               -> {"ok": true}
    {"cmd": "act", "obs": {...}, "present": {...}, "state": [...]}   -> {"ok": true, "actions": {...}}
    {"cmd": "close"}

Each message is a 4-byte big-endian length and that many bytes of JSON. A policy's exception is
answered as ``{"ok": false, "error": TYPE NAME, "where": CMD, "message": TEXT}``: the scorer records
only a fixed category (the text goes to the operator's private log).
"""

from __future__ import annotations

import ctypes
import importlib
import json
import os
import resource
import struct
import sys
from pathlib import Path
from typing import Any

MAX_INCOMING = 64 << 20
MAX_TEXT = 4000  # of an exception message (for the operator log)
PR_SET_DUMPABLE, PR_CAPBSET_DROP = 4, 24
_CAP_VERSION_3 = 0x20080522


def set_limits(limits: dict[str, Any]) -> None:
    """Hard resource limits for this process and everything it starts."""
    def hard(which: int, value: int) -> None:
        resource.setrlimit(which, (value, value))

    hard(resource.RLIMIT_AS, int(limits["memory_mb"]) << 20)
    cpu = max(1, int(round(float(limits["cpu_seconds"]))))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))  # SIGXCPU at the limit, SIGKILL a second later
    hard(resource.RLIMIT_FSIZE, int(limits.get("file_mb", 64)) << 20)
    hard(resource.RLIMIT_CORE, 0)
    hard(resource.RLIMIT_NOFILE, int(limits.get("open_files", 256)))
    if limits.get("processes"):
        hard(resource.RLIMIT_NPROC, int(limits["processes"]))


def _capset_zero(libc) -> None:
    class Header(ctypes.Structure):
        _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]

    class Data(ctypes.Structure):
        _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32),
                    ("inheritable", ctypes.c_uint32)]

    data = (Data * 2)()
    if libc.capset(ctypes.byref(Header(_CAP_VERSION_3, 0)), data) != 0:
        raise OSError(ctypes.get_errno(), "capset failed")


def drop_privileges(uid: int) -> None:
    """Root to ``uid`` for good: empty bounding set, no supplementary groups, no capabilities left."""
    libc = ctypes.CDLL(None, use_errno=True)
    last = int(Path("/proc/sys/kernel/cap_last_cap").read_text())
    for cap in range(last + 1):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), f"could not drop capability {cap} from the bounding set")
    os.setgroups([])
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)
    _capset_zero(libc)
    libc.prctl(PR_SET_DUMPABLE, 1, 0, 0, 0)  # ordinary /proc/self for the policy (ptrace is refused anyway)


def status() -> dict[str, str]:
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        out[key] = value.strip()
    return out


def check_unprivileged(uid: int | None) -> None:
    st = status()
    caps = [int(st.get(k, "0"), 16) for k in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb")]
    uids = {int(u) for u in st["Uid"].split()}
    if any(caps) or (uid is not None and uids != {uid}) or 0 in uids or st.get("NoNewPrivs") != "1":
        raise SystemExit(70)


# -- the protocol ---------------------------------------------------------------------------------
def read_frame(fd: int) -> dict | None:
    head = _read_exact(fd, 4)
    if head is None:
        return None
    (n,) = struct.unpack(">I", head)
    if n > MAX_INCOMING:
        raise SystemExit(71)
    body = _read_exact(fd, n)
    return None if body is None else json.loads(body)


def _read_exact(fd: int, n: int) -> bytes | None:
    chunks, got = [], 0
    while got < n:
        chunk = os.read(fd, min(n - got, 1 << 20))
        if not chunk:
            return None
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def write_frame(fd: int, obj: dict) -> None:
    data = json.dumps(obj, allow_nan=True).encode()
    data = struct.pack(">I", len(data)) + data
    while data:
        data = data[os.write(fd, data):]


# -- policies -------------------------------------------------------------------------------------
class ExportedPolicy:
    """A torch.export program from pz-export behind the policy interface."""

    def __init__(self, path: Path, spec: dict) -> None:
        import torch

        torch.set_num_threads(1)
        self._torch = torch
        files = {"meta.json": ""}
        self._program = torch.export.load(str(path), extra_files=files).module()
        meta = json.loads(files["meta.json"] or "{}")  # pz-export's contract: feature layout and padding
        for kind in ("cav_features", "light_features"):
            if meta.get(kind, spec[kind]) != spec[kind]:
                raise ValueError(f"the program was exported for {kind} {meta[kind]}, but this scenario "
                                 f"observes {spec[kind]}: export it again with this version of the suite")
        self._sizes = (len(spec["cav_features"]), len(spec["light_features"]))
        self._min_agents = int(meta.get("min_agents", 2))
        self._cav = [a for a in spec["agents"] if a.startswith("cav_")]
        self._tl = [a for a in spec["agents"] if a.startswith("tl_")]

    def act(self, observations, present, state=None):
        import numpy as np

        torch = self._torch
        cav = np.zeros((1, max(len(self._cav), self._min_agents), self._sizes[0]), np.float32)
        tl = np.zeros((1, max(len(self._tl), self._min_agents), self._sizes[1]), np.float32)
        for i, a in enumerate(self._cav):
            cav[0, i] = observations[a]
        for i, a in enumerate(self._tl):
            tl[0, i] = observations[a]
        with torch.no_grad():
            accel, switch = self._program(torch.from_numpy(cav), torch.from_numpy(tl))
        out = {a: float(accel[0, i]) for i, a in enumerate(self._cav)}
        out.update({a: int(switch[0, i]) for i, a in enumerate(self._tl)})
        return out


def build(msg: dict):
    folder, spec = Path(msg["folder"]), msg["spec"]
    if msg["kind"] == "export":
        return ExportedPolicy(folder / msg["policies"][spec["family"]], spec)
    sys.path.insert(0, str(folder))
    module_name, func = msg["entry_point"].split(":")
    return getattr(importlib.import_module(module_name), func)(spec)


def act(policy, msg: dict) -> dict:
    import numpy as np

    obs = {a: np.asarray(o, np.float32) for a, o in msg["obs"].items()}
    state = np.asarray(msg["state"], np.float32) if msg.get("state") is not None else None
    actions = policy.act(obs, msg["present"], state) if state is not None else policy.act(obs, msg["present"])
    return {"actions": {str(a): _jsonable(v) for a, v in dict(actions).items()}}


def _jsonable(v: Any) -> Any:
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


def _describe(exc: BaseException) -> tuple[str, str]:
    try:
        name = type(exc).__name__
        name = name if isinstance(name, str) else "?"
    except Exception:  # noqa: BLE001 - a hostile exception type
        name = "?"
    try:
        text = str(exc)[:MAX_TEXT]
    except Exception:  # noqa: BLE001
        text = ""
    return name[:100], text


def serve(read_fd: int, write_fd: int) -> None:
    """Answer init/reset/act until told to close (or the scorer goes away)."""
    policy = None
    while True:
        msg = read_frame(read_fd)
        if msg is None or msg.get("cmd") == "close":
            return
        cmd = msg.get("cmd")
        try:
            if cmd == "init":
                policy = build(msg)
                reply = {"wants_state": bool(getattr(policy, "wants_state", False))}
            elif cmd == "reset":
                if hasattr(policy, "reset"):
                    policy.reset(msg["episode"])
                reply = {}
            else:
                reply = act(policy, msg)
            write_frame(write_fd, {"ok": True, **reply})
        except BaseException as exc:  # report everything; the scorer decides
            name, text = _describe(exc)
            try:
                write_frame(write_fd, {"ok": False, "error": name, "where": str(cmd), "message": text})
            except Exception:  # noqa: BLE001
                return
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                return


def probe() -> dict[str, Any]:
    """What the sandbox looks like from inside (the scorer checks it once before scoring)."""
    import socket

    st = status()
    return {"uid": os.getuid(), "euid": os.geteuid(), "gid": os.getgid(), "groups": os.getgroups(),
            "caps": {k: st.get(k) for k in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb")},
            "no_new_privs": st.get("NoNewPrivs"), "seccomp": st.get("Seccomp"), "pid": os.getpid(),
            "net": sorted(name for _, name in socket.if_nameindex()), "cwd": os.getcwd(),
            "environ": sorted(os.environ), "numpy": _importable("numpy"),
            "writable": [d for d in ("/", "/tmp", "/dev", "/dev/shm", "/etc", "/sandbox", "/submission")
                         if _writable(d)]}


def _writable(folder: str) -> bool:
    try:
        with open(os.path.join(folder, ".probe"), "w"):
            pass
        os.unlink(os.path.join(folder, ".probe"))
        return True
    except OSError:
        return False


def _importable(name: str) -> bool:
    try:
        importlib.import_module(name)
        return True
    except ImportError:
        return False


def main() -> None:
    cfg = json.loads(sys.argv[1])
    set_limits(cfg["limits"])
    if cfg.get("drop_to") is not None:
        drop_privileges(int(cfg["drop_to"]))
    if cfg.get("sandboxed"):
        check_unprivileged(cfg.get("drop_to"))
    for path in reversed(cfg.get("path", [])):
        sys.path.insert(0, path)
    if cfg.get("probe"):
        write_frame(int(cfg["write_fd"]), {"ok": True, **probe()})
        return
    serve(int(cfg["read_fd"]), int(cfg["write_fd"]))


if __name__ == "__main__":
    main()
