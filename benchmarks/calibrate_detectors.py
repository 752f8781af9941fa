"""Fault-free statistics per scenario, from which the detector defaults in configs/families were set.

Runs fault-free episodes under nominal control (CAVs on SUMO's car-following, lights on their own
programme: ``control.actions = "never"``, no faults) and prints, per scenario, medians over seeds of:
the longest time any vehicle stays below each speed threshold (not waiting at a light), the longest
wait at a red light, the mean and the 5th percentile of the windowed outflow (veh/h) after
``throughput_after``, and collisions. Usage::

    python benchmarks/calibrate_detectors.py [--seeds 5] [--scenarios merge_0 ...]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

import mixedautonomy_env as ma
from mixedautonomy_env.detectors import red_links

THRESHOLDS = (0.1, 0.5, 1.0, 2.0)  # m/s


def episode_stats(sid: str, seed: int) -> dict[str, float]:
    env = ma.parallel_env(sid, faults=[], control={"actions": "never"},
                          detectors={"slow_speed": max(THRESHOLDS)})
    env.reset(seed=seed)
    dt, det = env.config.step_length, env.config.detectors
    red = red_links(env.network_info)
    since = {thr: {} for thr in THRESHOLDS}
    longest = dict.fromkeys(THRESHOLDS, 0.0)
    red_since: dict[str, float] = {}
    red_longest = 0.0
    window = max(1, round(det.throughput_window / dt))
    arrivals, outflows, crashes = [], [], 0
    t = 0.0
    while env.agents:
        env.step({})
        t += dt
        snap = env.snapshot
        crashes += len(snap.collisions)
        speed = dict(zip(snap.ids, snap.speed))
        held = {v for v, lane in zip(snap.slow_ids, snap.slow_lanes)
                if lane in red and all(snap.light_state[i][k] in "rRyYu" for i, ks in red[lane] for k in ks)}
        red_since = {v: red_since.get(v, t - dt) for v in held}
        red_longest = max([red_longest] + [t - s for s in red_since.values()])
        for thr in THRESHOLDS:
            now = {v: since[thr].get(v, t - dt) for v in snap.slow_ids if speed[v] < thr and v not in held}
            since[thr] = now
            longest[thr] = max([longest[thr]] + [t - s for s in now.values()])
        arrivals.append(len(snap.arrived))
        if t >= det.throughput_after and len(arrivals) >= window:
            outflows.append(3600 * sum(arrivals[-window:]) / (window * dt))
    env.close()
    out = {f"slow<{thr:g}": longest[thr] for thr in THRESHOLDS}
    out.update(red_wait=red_longest, crashes=crashes,
               outflow_mean=float(np.mean(outflows)) if outflows else 0.0,
               outflow_p5=float(np.percentile(outflows, 5)) if outflows else 0.0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--scenarios", nargs="+", default=list(ma.list_scenarios()))
    args = parser.parse_args()
    keys = None
    for sid in args.scenarios:
        runs = [episode_stats(sid, seed) for seed in range(args.seeds)]
        if keys is None:
            keys = list(runs[0])
            print(f"{'scenario':20s} " + " ".join(f"{k:>12s}" for k in keys) + "   (medians; max over seeds)")
        med = {k: statistics.median(r[k] for r in runs) for k in keys}
        top = {k: max(r[k] for r in runs) for k in keys}
        print(f"{sid:20s} " + " ".join(f"{med[k]:12.1f}" for k in keys))
        print(f"{'  max':20s} " + " ".join(f"{top[k]:12.1f}" for k in keys))


if __name__ == "__main__":
    main()
