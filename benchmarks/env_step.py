"""Env throughput, reset cost and fault-machinery cost against plain SUMO, side by side in one run.

For the largest variant of each family (override with ``--scenarios``) it measures, as medians over
``--reps`` episodes with the same seeds:

1. throughput: the plain ``sumo`` binary (SUMO's own ``Duration``, loading excluded, with the same
   options and the same edge-data request the env makes) and a bare libsumo loop (``load`` then
   ``simulationStep`` only, same files and request) against the env with seeded random actions
   (sampled before the clock starts) and no faults; ratios in SUMO steps/s and in vehicle-steps/s
   (random actions change the traffic, so vehicle-steps compare equal work), and the share of the
   env's time spent inside SUMO's own step;
2. nominal: the env with ``control.actions = "never"`` and no faults (CAVs on SUMO's car-following,
   lights on their programmes: the binary's traffic) against the binary and the bare libsumo loop,
   and its share of time inside SUMO's step (what is left for the env's own work);
3. reset: ``env.reset()`` against libsumo's ``load()`` of the same files + 1 step (and + the
   warm-up steps, which the env's reset also simulates);
4. faults: the env with its default fault schedule against no faults (same seeds and actions),
   per env step and per vehicle-step, and the share of step time spent in injectors, detectors,
   recovery windows and metrics.

Usage: ``python benchmarks/env_step.py [--reps 5] [--scenarios grid_1 bottleneck_2]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator

import mixedautonomy_env as ma
from mixedautonomy_env.detectors import FaultDetectors
from mixedautonomy_env.faults import Injectors
from mixedautonomy_env.kernel import write_edge_data_request
from mixedautonomy_env.metrics import EpisodeMetrics
from mixedautonomy_env.networks import sumo_version
from mixedautonomy_env.recovery import RecoveryTracker

LARGEST = ("figure_eight_2", "merge_2", "grid_1", "bottleneck_2")
NOMINAL = {"faults": [], "control": {"actions": "never"}}


def binary_run(env: ma.MixedAutonomyEnv, seed: int) -> tuple[float, int, int]:
    """SUMO's own Duration (s), vehicle-steps and SUMO steps of one plain-binary episode."""
    start, end = env.episode_span
    with tempfile.TemporaryDirectory() as tmp:
        extra = ["-a", write_edge_data_request(tmp, start, end)]
        args = env.sumo_args(seed) + extra + ["--end", f"{end:g}", "--duration-log.statistics", "true"]
        out = subprocess.run(["sumo", *args], capture_output=True, text=True, check=True).stdout
    duration = float(re.search(r"Duration: ([\d.]+)s", out).group(1))
    ups = float(re.search(r"UPS: ([\d.]+)", out).group(1))
    return duration, round(ups * duration), round(end / env.config.sim_step)


BARE_LOOP = """
import json, sys, time
import libsumo
args, steps = json.loads(sys.argv[1]), int(sys.argv[2])
libsumo.start(["sumo", *args])
t0 = time.perf_counter()
for _ in range(steps):
    libsumo.simulationStep()
print(steps / (time.perf_counter() - t0))
libsumo.close()
"""


def libsumo_loop(env: ma.MixedAutonomyEnv, seed: int) -> float:
    """SUMO steps/s of a bare libsumo loop (``simulationStep`` only, no reads, loading excluded)
    over the binary's span with the env's files, options and edge-data request; in a child process,
    so that it does not take this process's libsumo from the envs."""
    start, end = env.episode_span
    with tempfile.TemporaryDirectory() as tmp:
        args = [*env.sumo_args(seed), "-a", write_edge_data_request(tmp, start, end)]
        out = subprocess.run([sys.executable, "-c", BARE_LOOP, json.dumps(args), str(round(end / env.config.sim_step))],
                             capture_output=True, text=True, check=True).stdout
    return float(out.split()[-1])


def env_run(env: ma.MixedAutonomyEnv, seed: int, act: bool = True, timers: dict | None = None):
    """(wall s, env steps, vehicle-steps, SUMO share) of one episode; actions sampled beforehand."""
    env.reset(seed=seed)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)
    pool = [{a: env.action_space(a).sample() for a in env.possible_agents} if act else {} for _ in range(64)]
    kernel = env.simulation.kernel
    sumo0 = kernel.sumo_seconds
    if timers is not None:
        timers.clear()
    steps = vehicle_steps = 0
    t0 = time.perf_counter()
    while env.agents:
        env.step(pool[steps % len(pool)])
        steps += 1
        vehicle_steps += len(env.snapshot.ids) * env.config.sims_per_step  # vehicles counted per SUMO step
    wall = time.perf_counter() - t0
    return wall, steps, vehicle_steps, (kernel.sumo_seconds - sumo0) / wall


FAULT_MACHINERY = {"injectors": (Injectors, "plan"), "detectors": (FaultDetectors, "step"),
                   "recovery": (RecoveryTracker, "step"), "metrics": (EpisodeMetrics, "add")}


@contextlib.contextmanager
def instrument() -> Iterator[dict[str, float]]:
    """Time the fault machinery's per-step methods (on their classes, so every env in this process)
    while the block runs; yields the running totals in s by part, and restores the methods."""
    totals: dict[str, float] = {}
    saved = {name: getattr(cls, method) for name, (cls, method) in FAULT_MACHINERY.items()}
    for name, (cls, method) in FAULT_MACHINERY.items():
        def timed(*a, _inner=saved[name], _name=name, **k):
            t = time.perf_counter()
            try:
                return _inner(*a, **k)
            finally:
                totals[_name] = totals.get(_name, 0.0) + time.perf_counter() - t
        setattr(cls, method, timed)
    try:
        yield totals
    finally:
        for name, (cls, method) in FAULT_MACHINERY.items():
            setattr(cls, method, saved[name])


def libsumo_load(env: ma.MixedAutonomyEnv, reps: int, steps: int) -> float:
    """Median s of libsumo's load() of the env's files (with its edge-data request) + ``steps`` steps."""
    import libsumo

    with tempfile.TemporaryDirectory() as tmp:
        extra = ["-a", write_edge_data_request(tmp, *env.episode_span)]
        libsumo.start(["sumo", *env.sumo_args(1), *extra])
        times = []
        for r in range(reps):
            t0 = time.perf_counter()
            libsumo.load([*env.sumo_args(100 + r), *extra])
            for _ in range(steps):
                libsumo.simulationStep()
            times.append(time.perf_counter() - t0)
        libsumo.close()
    return statistics.median(times)


def med(xs) -> float:
    return statistics.median(list(xs))


def paired(rates: list[float], base: list[float]) -> float:
    """Median over seeds of a rate over the base rate of the same seed."""
    return med(r / b for r, b in zip(rates, base))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--scenarios", nargs="+", default=list(LARGEST))
    args = parser.parse_args()
    seeds = range(args.reps)
    print(f"SUMO {sumo_version()}; medians over {args.reps} episodes (seeds 0..{args.reps - 1})\n")
    rows = []
    for sid in args.scenarios:
        probe = ma.parallel_env(sid, faults=[])
        cfg = probe.config
        load1 = libsumo_load(probe, args.reps, 1)
        load_warm = libsumo_load(probe, args.reps, 1 + cfg.warmup_steps * cfg.sims_per_step)
        k = cfg.sims_per_step
        bins, bares, free, nominal = [], [], [], []
        for s in seeds:  # interleaved per seed: a change of machine load hits every column alike
            bins.append(binary_run(probe, s))
            bares.append(libsumo_loop(probe, s))
            for act, runs in ((True, free), (False, nominal)):
                env = ma.parallel_env(sid, faults=[]) if act else ma.parallel_env(sid, **NOMINAL)
                runs.append(env_run(env, s, act=act))
                env.close()

        env = ma.parallel_env(sid, faults=[])
        env.reset(seed=0)
        resets = []
        for r in seeds:
            t0 = time.perf_counter()
            env.reset(seed=100 + r)
            resets.append(time.perf_counter() - t0)
        env.close()
        faulty_env = ma.parallel_env(sid)
        faulty_env.reset(seed=0)
        faulty, shares = [], []
        with instrument() as timers:
            for s in seeds:
                faulty.append(env_run(faulty_env, s, timers=timers))
                shares.append(sum(timers.values()) / faulty[-1][0])
        faulty_env.close()

        bin_rate, bin_vrate = [b[2] / b[0] for b in bins], [b[1] / b[0] for b in bins]
        rate, vrate = [r[1] * k / r[0] for r in free], [r[2] / r[0] for r in free]
        n_rate, n_vrate = [r[1] * k / r[0] for r in nominal], [r[2] / r[0] for r in nominal]
        rows.append({
            "sid": sid, "bin": med(bin_rate), "bare": med(bares), "env_steps": med(rate) / k,
            "ratio": paired(rate, bin_rate), "vratio": paired(vrate, bin_vrate), "in_sumo": med(r[3] for r in free),
            "nominal_steps": med(n_rate) / k, "nominal_ratio": paired(n_rate, bin_rate),
            "nominal_vratio": paired(n_vrate, bin_vrate), "nominal_bare": paired(n_rate, bares),
            "nominal_in_sumo": med(r[3] for r in nominal),
            "reset_ms": 1e3 * med(resets), "load_ms": 1e3 * load1, "load_warm_ms": 1e3 * load_warm,
            "fault_step": med(f[0] / f[1] for f in faulty) / med(r[0] / r[1] for r in free),
            "fault_vstep": med(f[0] / f[2] for f in faulty) / med(r[0] / r[2] for r in free),
            "machinery": med(shares),
        })
    print("1-2. throughput against the plain sumo binary and a bare libsumo loop (same network, demand, seed "
          "and options)")
    print(f"{'scenario':16s} {'binary st/s':>11s} {'libsumo st/s':>12s} | {'env steps/s':>11s} {'st/s ratio':>10s} "
          f"{'vst/s ratio':>11s} {'in SUMO':>8s} | {'nominal steps/s':>15s} {'st/s ratio':>10s} {'vst/s ratio':>11s} "
          f"{'vs libsumo':>10s} {'in SUMO':>8s}")
    for r in rows:
        print(f"{r['sid']:16s} {r['bin']:11.0f} {r['bare']:12.0f} | {r['env_steps']:11.0f} {r['ratio']:10.2f} "
              f"{r['vratio']:11.2f} {r['in_sumo']:8.0%} | {r['nominal_steps']:15.0f} {r['nominal_ratio']:10.2f} "
              f"{r['nominal_vratio']:11.2f} {r['nominal_bare']:10.2f} {r['nominal_in_sumo']:8.0%}")
    print("\n3. reset against libsumo's own load of the same network")
    print(f"{'scenario':16s} {'reset ms':>9s} {'load+1 ms':>10s} {'ratio':>6s} {'load+warm-up ms':>16s} {'ratio':>6s}")
    for r in rows:
        print(f"{r['sid']:16s} {r['reset_ms']:9.1f} {r['load_ms']:10.1f} {r['reset_ms'] / r['load_ms']:6.2f} "
              f"{r['load_warm_ms']:16.1f} {r['reset_ms'] / r['load_warm_ms']:6.2f}")
    print("\n4. default fault schedule against no faults (same seeds and random actions)")
    print(f"{'scenario':16s} {'time/step ratio':>15s} {'time/veh-step ratio':>19s} {'machinery share':>15s}")
    for r in rows:
        print(f"{r['sid']:16s} {r['fault_step']:15.2f} {r['fault_vstep']:19.2f} {r['machinery']:15.1%}")
    print("\nst/s: SUMO steps per second (env steps x sims_per_step); vst/s: vehicle-steps per second; ratios are")
    print("medians over seeds of env / binary of the same seed, except 'vs libsumo' (nominal env / bare libsumo")
    print("loop); seeds run interleaved (binary, libsumo, random, nominal per seed);")
    print("'in SUMO': share of the env's wall time inside SUMO's simulationStep; 'machinery': share of the faulty")
    print("env's step time spent in injectors, detectors, recovery windows and metrics.")


if __name__ == "__main__":
    main()
