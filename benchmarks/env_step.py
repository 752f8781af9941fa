"""Env throughput and reset cost against plain SUMO, measured side by side in one run.

For the largest variant of each family it prints:

* the plain ``sumo`` binary on the same network, demand, options and seed (SUMO's own ``Duration``,
  which excludes loading), as simulation steps per second;
* the env with seeded random actions: env steps/s, the same as simulation steps/s, vehicle-steps/s,
  and the share of its wall time spent inside SUMO's step;
* the ratios env / binary in simulation steps/s and in vehicle-steps/s (random actions change the
  traffic, so the vehicle-step ratio compares equal work);
* ``reset()`` against libsumo's own ``load()`` + one step of the same network, and against
  ``load()`` + the scenario's warm-up steps.

Numbers are medians over ``--reps`` repetitions. Usage::

    python benchmarks/env_step.py [--reps 5] [--scenarios grid_1 bottleneck_2 ...]
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import tempfile
import time

import mixedautonomy_env as ma
from mixedautonomy_env.simulation import write_edge_data_request

LARGEST = ("figure_eight_2", "merge_2", "grid_1", "bottleneck_2")


def binary_run(env: ma.MixedAutonomyEnv, seed: int, edge_data: bool = True) -> tuple[float, int]:
    """SUMO's own Duration (s) and vehicle-steps for one episode of the plain binary.

    With ``edge_data`` SUMO also keeps the per-edge emission totals that the env asks for, so both
    sides do the same SUMO work.
    """
    cfg = env.config
    end = env._episode_end
    with tempfile.TemporaryDirectory() as tmp:
        extra = ["-a", write_edge_data_request(tmp, end)] if edge_data else []
        args = env._sumo_args(seed) + extra + ["--end", f"{end:g}", "--duration-log.statistics", "true"]
        out = subprocess.run(["sumo", *args], capture_output=True, text=True, check=True).stdout
    duration = float(re.search(r"Duration: ([\d.]+)s", out).group(1))
    ups = float(re.search(r"UPS: ([\d.]+)", out).group(1))
    del cfg
    return duration, round(ups * duration)


def env_run(env: ma.MixedAutonomyEnv, seed: int) -> tuple[float, int, int, float]:
    """Wall time (s) of one episode with seeded random actions, env steps, vehicle-steps, SUMO share.

    Actions are sampled before the clock starts, so policy cost is not counted.
    """
    env.reset(seed=seed)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)
    pool = [{a: env.action_space(a).sample() for a in env.possible_agents} for _ in range(64)]
    kernel = env._sim.kernel
    sumo0 = kernel.sumo_seconds
    steps = vehicle_steps = 0
    t0 = time.perf_counter()
    while env.agents:
        env.step(pool[steps % len(pool)])
        steps += 1
        vehicle_steps += len(env._snap.ids)
    wall = time.perf_counter() - t0
    return wall, steps, vehicle_steps, (kernel.sumo_seconds - sumo0) / wall


def reset_times(env: ma.MixedAutonomyEnv, reps: int) -> float:
    times = []
    for r in range(reps):
        t0 = time.perf_counter()
        env.reset(seed=100 + r)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def libsumo_load_times(env: ma.MixedAutonomyEnv, reps: int, warmup_steps: int) -> float:
    """libsumo's load() of the same files + 1 + ``warmup_steps`` plain steps (median, s)."""
    import libsumo

    cfg = env.config
    args = env._sumo_args(1)
    libsumo.start(["sumo", *args])
    times = []
    for r in range(reps):
        t0 = time.perf_counter()
        libsumo.load(env._sumo_args(100 + r))
        for _ in range(1 + warmup_steps * cfg.sims_per_step):
            libsumo.simulationStep()
        times.append(time.perf_counter() - t0)
    libsumo.close()
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--scenarios", nargs="+", default=list(LARGEST))
    args = parser.parse_args()
    print(f"SUMO {ma.networks.sumo_version()}, median of {args.reps} episodes each, seeded random actions")
    header = (f"{'scenario':16s} {'binary st/s':>11s} {'env steps/s':>11s} {'ratio':>6s} {'binary vst/s':>12s} "
              f"{'env vst/s':>10s} {'ratio':>6s} {'in SUMO':>7s} | {'reset ms':>8s} {'load ms':>8s} {'ratio':>6s} "
              f"{'load+warm':>9s} {'ratio':>6s}")
    print(header)
    for sid in args.scenarios:
        probe = ma.parallel_env(sid)
        cfg = probe.config
        load = libsumo_load_times(probe, args.reps, 0)
        load_warm = libsumo_load_times(probe, args.reps, cfg.warmup_steps) if cfg.warmup_steps else load
        env = ma.parallel_env(sid)
        env.reset(seed=0)  # builds caches, claims libsumo
        reset = reset_times(env, args.reps)
        runs = [env_run(env, seed) for seed in range(args.reps)]
        env.close()
        bins = [binary_run(probe, seed) for seed in range(args.reps)]
        sim_steps = runs[0][1] * cfg.sims_per_step
        env_rate = statistics.median(r[1] * cfg.sims_per_step / r[0] for r in runs)
        env_vrate = statistics.median(r[2] / r[0] for r in runs)
        sumo_share = statistics.median(r[3] for r in runs)
        bin_rate = statistics.median((sim_steps + cfg.warmup_steps * cfg.sims_per_step + 1) / b[0] for b in bins)
        bin_vrate = statistics.median(b[1] / b[0] for b in bins)
        print(f"{sid:16s} {bin_rate:11.0f} {env_rate / cfg.sims_per_step:11.0f} {env_rate / bin_rate:6.2f} "
              f"{bin_vrate:12.0f} {env_vrate:10.0f} {env_vrate / bin_vrate:6.2f} {sumo_share:7.0%} | "
              f"{1e3 * reset:8.1f} {1e3 * load:8.1f} {reset / load:6.2f} {1e3 * load_warm:9.1f} "
              f"{reset / load_warm:6.2f}")
    print("st/s: SUMO steps per second; ratio compares SUMO steps/s (env steps x sims_per_step); vst/s: vehicle-steps/s;")
    print("'in SUMO': share of the env's step time spent in SUMO's own simulationStep.")


if __name__ == "__main__":
    main()
