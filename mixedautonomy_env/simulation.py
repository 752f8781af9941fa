"""Where the kernel runs: one small :class:`Simulation` protocol, in this process or a worker.

libsumo holds one simulation per process and silently replaces the first when a second starts.
:func:`open_simulation` therefore gives the first caller in a process the in-process kernel
(:class:`InProcessSimulation`) and later callers a :class:`WorkerSimulation`: the same
:class:`~mixedautonomy_env.kernel.Kernel` in a child process (started with ``python -c``), reached over
a pipe with one round trip per env step. Both run the same code on the same inputs, so trajectories
are identical; the worker is slower per step.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import struct
import subprocess
import sys
import warnings
from typing import Any, Protocol

from mixedautonomy_env.config import ScenarioConfig
from mixedautonomy_env.kernel import Kernel, NetworkInfo, Snapshot, StepRequest

logger = logging.getLogger(__name__)


class Simulation(Protocol):
    """What the env needs of a simulation, wherever it runs (see :class:`Kernel` for the contracts)."""

    in_process: bool
    info: NetworkInfo | None

    def start(self, *args: Any) -> NetworkInfo: ...
    def step(self, req: StepRequest) -> Snapshot: ...
    def vehicles(self) -> dict[str, Any]: ...
    def episode_totals(self) -> dict[str, float]: ...
    def positions(self) -> dict[str, Any]: ...
    def lane_shapes(self) -> dict[str, list[tuple[float, float]]]: ...
    def run_nominal(self, warmup: int, horizon: int, substeps: int) -> tuple[tuple[str, ...], Any, Any, Any]: ...
    def vehicle_type(self, vid: str) -> str: ...
    def road(self, vid: str) -> str: ...
    def allowed_speed(self, vid: str) -> float: ...
    def stop_distance(self, vid: str, decel: float) -> float | None: ...
    def close(self) -> None: ...


def sumo_command(cfg: ScenarioConfig, net_file: Any, route_file: Any, seed: int) -> list[str]:
    """The SUMO command line (without the binary and the edge-data request) of an episode of ``cfg``
    with SUMO seed ``seed``: network, routes, step length, seed and the scenario's ``[sumo]`` options."""
    s = cfg.sumo
    return [
        "-n", str(net_file), "-r", str(route_file),
        "--step-length", f"{cfg.sim_step:g}", "--seed", str(seed),
        "--no-step-log", "true", "--no-warnings", "true",
        "--time-to-teleport", f"{s.time_to_teleport:g}",
        "--collision.action", s.collision_action, "--collision.stoptime", f"{s.collision_stoptime:g}",
        "--collision.check-junctions", "true",
    ]


# -- process ownership and the worker route -------------------------------------------------
_OWNER: object | None = None  # the in-process simulation holding libsumo, if any


class InProcessSimulation:
    """The kernel in this process (libsumo's one simulation)."""

    in_process = True

    def __init__(self) -> None:
        global _OWNER
        self.kernel = Kernel()
        _OWNER = self

    def __getattr__(self, name: str) -> Any:
        return getattr(self.kernel, name)

    def close(self) -> None:
        global _OWNER
        self.kernel.close()
        if _OWNER is self:
            _OWNER = None


class WorkerSimulation:
    """The kernel in a child process; every method is one pipe round trip."""

    in_process = False

    def __init__(self) -> None:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        self._proc = subprocess.Popen(
            [sys.executable, "-c",
             f"from mixedautonomy_env.simulation import serve; serve({to_child_r}, {from_child_w})"],
            pass_fds=(to_child_r, from_child_w), stdin=subprocess.DEVNULL,
        )
        os.close(to_child_r)
        os.close(from_child_w)
        self._out = os.fdopen(to_child_w, "wb", buffering=0)
        self._in = os.fdopen(from_child_r, "rb", buffering=0)
        self.info: NetworkInfo | None = None

    @property
    def alive(self) -> bool:
        """Whether the worker process is still running (the env's reset() replaces a dead one)."""
        return self._proc.poll() is None

    @property
    def pid(self) -> int:
        """The worker process's id (for diagnostics and tests that end it)."""
        return self._proc.pid

    def _rpc(self, method: str, *args: Any) -> Any:
        if self._proc.poll() is not None:
            raise RuntimeError(f"the SUMO worker process exited (code {self._proc.returncode}); "
                               f"reset() starts a new one")
        try:
            _send(self._out, (method, args))
            ok, value = _recv(self._in)
        except (OSError, EOFError) as exc:  # it died during this call
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(timeout=5)
            raise RuntimeError(f"the SUMO worker process exited (code {self._proc.returncode}) during "
                               f"{method}(); reset() starts a new one") from exc
        if not ok:
            raise value
        return value

    def start(self, *args: Any) -> NetworkInfo:
        self.info = self._rpc("start", *args)
        return self.info

    def step(self, req: StepRequest) -> Snapshot:
        return self._rpc("step", req)

    def vehicles(self) -> dict[str, Any]:
        return self._rpc("vehicles")

    def episode_totals(self) -> dict[str, float]:
        return self._rpc("episode_totals")

    def positions(self) -> dict[str, Any]:
        return self._rpc("positions")

    def lane_shapes(self) -> dict[str, list[tuple[float, float]]]:
        return self._rpc("lane_shapes")

    def call(self, domain: str, method: str, *args: Any) -> Any:
        return self._rpc("call", domain, method, *args)

    def run_nominal(self, warmup: int, horizon: int, substeps: int) -> tuple[tuple[str, ...], Any, Any, Any]:
        return self._rpc("run_nominal", warmup, horizon, substeps)

    def vehicle_type(self, vid: str) -> str:
        return self._rpc("vehicle_type", vid)

    def road(self, vid: str) -> str:
        return self._rpc("road", vid)

    def allowed_speed(self, vid: str) -> float:
        return self._rpc("allowed_speed", vid)

    def stop_distance(self, vid: str, decel: float) -> float | None:
        return self._rpc("stop_distance", vid, decel)

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                _send(self._out, ("exit", ()))
                self._proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self._proc.kill()
        for f in (self._out, self._in):
            with contextlib.suppress(OSError):
                f.close()


def open_simulation() -> Simulation:
    """The in-process kernel if libsumo is free in this process, else a worker (with a warning)."""
    if _OWNER is None:
        return InProcessSimulation()
    warnings.warn(
        "libsumo runs one simulation per process and another environment holds it, so this "
        "environment runs SUMO in a worker process. Results are identical but each step is slower; "
        "for speed use one environment per process (e.g. TorchRL ParallelEnv or a vector env).",
        RuntimeWarning,
        stacklevel=3,
    )
    return WorkerSimulation()


def _send(f, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(struct.pack("<Q", len(data)) + data)


def _recv(f) -> Any:
    head = _read_exact(f, 8)
    return pickle.loads(_read_exact(f, struct.unpack("<Q", head)[0]))


def _read_exact(f, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            raise EOFError("the SUMO worker closed its pipe")
        buf += chunk
    return bytes(buf)


def serve(read_fd: int, write_fd: int) -> None:
    """Worker loop: run kernel methods sent by the parent until told to exit."""
    os.dup2(2, 1)  # SUMO's own prints must not reach the protocol pipe
    inp, out = os.fdopen(read_fd, "rb", buffering=0), os.fdopen(write_fd, "wb", buffering=0)
    kernel = Kernel()
    while True:
        try:
            method, args = _recv(inp)
        except EOFError:
            break
        if method == "exit":
            break
        try:
            reply = (True, getattr(kernel, method)(*args))
        except Exception as exc:  # the parent re-raises it
            reply = (False, exc if _picklable(exc) else RuntimeError(f"{type(exc).__name__}: {exc}"))
        _send(out, reply)
    kernel.close()


def _picklable(obj: Any) -> bool:
    try:
        pickle.loads(pickle.dumps(obj))
        return True
    except Exception:
        return False
