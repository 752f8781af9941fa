"""Scenario values a family derives from its network and measures on fault-free episodes, cached.

The families of the paper set every detector threshold in their TOML (measured once by
``benchmarks/calibrate_detectors.py``). A family that cannot - a user network
(:mod:`mixedautonomy_env.families.sumo_files`) - has the optional hooks ``prepare``, ``calibrate`` and
``derive`` (see :class:`~mixedautonomy_env.families.base.Family`), and :func:`complete` fills in the
keys the scenario leaves out, when it loads:

1. ``prepare(data, base)``: file paths resolved and read, values derived from the files alone
   (the user network's ``horizon``);
2. :func:`measure`: the fault-free twins of the episodes ``reset(seed=s)``, s in :data:`SEEDS`
   (no faults, no actions), run once and their raw readings cached as JSON in the network's cache
   folder, ``networks/<family>-<key>/calibration/<key>.json``, keyed by the network's cache key (the
   net file's SHA-256), the route file's content hash (the demand, CAV share and vehicle types included)
   and every config value that changes a fault-free run (timing, vehicle types, SUMO options,
   ``detectors.slow_speed``). Delete the folder to measure again;
3. :func:`thresholds`: the detector keys the family lists in ``calibrate``, by the rule below;
4. ``derive(cfg, measured)``: the remaining derived values (the user network's CAV slots and fault
   schedule).

Keys the scenario sets (its TOML or the overrides) are kept as given. The thresholds rule, from the
fault-free readings of all seeds (a threshold above every fault-free reading, so that a fault-free run
raises no alarm, with a margin for the seeds not measured):

* ``slow_time`` = max(10 s, 1.5 x the longest time a vehicle stood below ``slow_speed`` away from a
  red light); ``red_wait_limit`` = max(90 s, 1.5 x the longest wait at a red light);
* ``light_stuck_time`` = max(the longest a light showed one signal, ``control.max_green`` + the
  longest yellow) + 10 s;
* ``reference_outflow`` = the mean outflow over ``throughput_window`` after ``throughput_after`` =
  the first time the windowed outflow reached 3/4 of its second-half mean (at least one window);
  ``throughput_fraction`` = min(0.5, 0.8 x the lowest windowed outflow after that / the reference);
  a fraction below 0.2 (a demand that ebbs, e.g. trips that end before the horizon) switches the
  throughput detector off (``reference_outflow`` = 0).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from mixedautonomy_env import families
from mixedautonomy_env.config import (
    Detectors,
    ScenarioConfig,
    build_config,
    config_to_dict,
    merge_tables,
    validate_scenario,
)
from mixedautonomy_env.demand import build_demand, vehicle_types
from mixedautonomy_env.detectors import red_links
from mixedautonomy_env.kernel import StepRequest
from mixedautonomy_env.networks import cache_key
from mixedautonomy_env.simulation import open_simulation, sumo_command

logger = logging.getLogger(__name__)

CALIBRATION_VERSION = 1  # bump when what measure() records changes
SEEDS = (0, 1)  # reset seeds whose fault-free twins are measured
_DEFAULTS = Detectors()


def complete(data: dict[str, Any], base: Path | None = None) -> dict[str, Any]:
    """The scenario table ``data`` (family TOML, variant and overrides merged) with the values its
    family derives and measures filled in where ``data`` leaves them out; ``data`` itself for the
    families without the hooks. ``base``: the folder relative file paths are read from (the scenario
    TOML's; None: the working folder). Raises ConfigError for bad input, before SUMO runs."""
    family = families.FAMILIES.get(data.get("family"))
    prepare = getattr(family, "prepare", None)
    if prepare is None:
        return data
    data = prepare(data, base)
    draft = validate_scenario(build_config(ScenarioConfig, merge_tables(data, {"faults": []})))
    measured = measure(draft)
    given = data.get("detectors") or {}
    found = {k: v for k, v in thresholds(measured, draft).items() if k in family.calibrate and k not in given}
    calibrated = dataclasses.replace(draft, detectors=dataclasses.replace(draft.detectors, **found))
    return merge_tables({"detectors": found, **family.derive(calibrated, measured)}, data)


def measure(cfg: ScenarioConfig) -> dict[str, Any]:
    """The fault-free readings of ``cfg`` (see the module docstring), from the cache or measured now:
    per seed the arrivals and vehicle counts of every env step and the longest slow spell away from
    and at red lights, signal shown and yellow (s); ``filled_s`` (when the network holds 3/4 of its
    later mean number of vehicles) and ``vehicles_mean`` (the mean number after that)."""
    net = families.build_network(cfg.network)
    demand = build_demand(cfg, net)
    key = cache_key(net.key, demand.route_file.name, cfg.horizon, cfg.sim_step, cfg.sims_per_step,
                    cfg.warmup_steps, {**config_to_dict(cfg.sumo), "emissions": None},  # totals: no effect
                    config_to_dict(cfg.human), config_to_dict(cfg.cav),
                    cfg.detectors.slow_speed, cfg.detectors.light_wait, SEEDS, CALIBRATION_VERSION)
    path = net.net_file.parent / "calibration" / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    logger.info("%s: calibrating the detectors on %d fault-free episodes (cached in %s)", cfg.id, len(SEEDS), path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a worker process when libsumo is taken
        sim = open_simulation()
    try:
        runs = [_episode(sim, cfg, net, demand, seed) for seed in SEEDS]
    finally:
        sim.close()
    dt = cfg.step_length
    count = np.array([r["count"] for r in runs], float)
    later = count[:, count.shape[1] // 2:].mean() if count.size else 0.0
    filled = int(np.argmax(count.mean(axis=0) >= 0.75 * later)) if later > 0 else 0
    out = {"version": CALIBRATION_VERSION, "seeds": list(SEEDS), "step_s": dt, "runs": runs,
           "filled_s": (filled + 1) * dt, "vehicles_mean": float(count[:, filled:].mean()) if count.size else 0.0}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(out) + "\n")
    tmp.replace(path)
    return out


def _episode(sim: Any, cfg: ScenarioConfig, net: Any, demand: Any, seed: int) -> dict[str, Any]:
    """One fault-free, action-free episode as ``reset(seed=seed)`` starts its twin; its readings."""
    rng, _ = seeding.np_random(seed)
    sumo_seed, _, noise_seed = (int(x) for x in rng.integers(0, 2**31 - 1, 3))
    spec, dt = net.spec, cfg.step_length
    start = cfg.sim_step + cfg.warmup_steps * dt
    types = vehicle_types(cfg)
    info = sim.start(sumo_command(cfg, net.net_file, demand.route_file, sumo_seed), demand.modes,
                     {tl: spec.approaches[tl] for tl in spec.lights}, cfg.sim_step, (start, start + cfg.horizon * dt),
                     cfg.detectors.slow_speed, noise_seed, {}, False,
                     {name: vt.accel_noise for name, vt in types.items() if vt.accel_noise > 0},
                     cfg.detectors.light_wait == "queue")
    red = red_links(info)

    def held(lane: str, states: tuple[str, ...]) -> bool:  # as FaultDetectors judges it (light_wait "lane")
        lights = red.get(lane)
        return bool(lights) and all(states[i][k] in "rRyYu" for i, links in lights for k in links)

    sim.step(StepRequest(substeps=1))
    for _ in range(cfg.warmup_steps):
        sim.step(StepRequest(substeps=cfg.sims_per_step))
    spells: dict[str, tuple[bool, float]] = {}
    shown: list[tuple[str, float]] = []
    free = at_red = longest = yellow = 0.0
    arrivals, count = [], []
    for k in range(1, cfg.horizon + 1):
        snap, t = sim.step(StepRequest(substeps=cfg.sims_per_step)), k * dt
        now = {}
        for j, (vid, lane) in enumerate(zip(snap.slow_ids, snap.slow_lanes)):
            waiting = snap.slow_held[j] if snap.slow_held else held(lane, snap.light_state)
            before = spells.get(vid)
            now[vid] = (waiting, t - dt if before is None or before[0] != waiting else before[1])
            if waiting:
                at_red = max(at_red, t - now[vid][1])
            else:
                free = max(free, t - now[vid][1])
        spells = now
        if not shown:
            shown = [(s, t) for s in snap.light_state]
        for i, state in enumerate(snap.light_state):
            if state != shown[i][0]:
                shown[i] = (state, t)
            span = t - shown[i][1] + dt
            longest = max(longest, span)
            if "y" in state.lower():
                yellow = max(yellow, span)
        arrivals.append(len(snap.arrived))
        count.append(len(snap.ids))
    return {"seed": seed, "free_slow_s": free, "red_wait_s": at_red, "shown_s": longest, "yellow_s": yellow,
            "arrivals": arrivals, "count": count}


def thresholds(measured: dict[str, Any], cfg: ScenarioConfig) -> dict[str, float]:
    """Detector thresholds of ``cfg`` from fault-free readings, by the rule in the module docstring."""
    runs, d, dt = measured["runs"], cfg.detectors, cfg.step_length
    out = {"slow_time": float(max(_DEFAULTS.slow_time, math.ceil(1.5 * max(r["free_slow_s"] for r in runs)))),
           "red_wait_limit": float(max(_DEFAULTS.red_wait_limit, math.ceil(1.5 * max(r["red_wait_s"] for r in runs))))}
    if cfg.network.has_lights:
        longest = max(max(r["shown_s"] for r in runs), cfg.control.max_green + max(r["yellow_s"] for r in runs))
        out["light_stuck_time"] = float(math.ceil(longest + 10.0))
    n = max(1, round(d.throughput_window / dt))
    arrivals = np.array([r["arrivals"] for r in runs], float)
    off = {"reference_outflow": 0.0, "throughput_after": float(_DEFAULTS.throughput_after),
           "throughput_fraction": float(_DEFAULTS.throughput_fraction)}
    if arrivals.shape[1] <= n:
        return {**out, **off}
    sums = np.cumsum(arrivals, axis=1)
    windows = np.concatenate([sums[:, n - 1:n], sums[:, n:] - sums[:, :-n]], axis=1)  # steps n.. (1-based)
    flow = 3600.0 * windows / (n * dt)  # veh/h over the window ending at step k = n + j
    second = flow[:, flow.shape[1] // 2:].mean()
    if second <= 0:
        return {**out, **off}
    reached = int(np.argmax(flow.mean(axis=0) >= 0.75 * second))
    after = float(math.ceil(max(n * dt, (n + reached) * dt)))
    first = max(0, round(after / dt) - n)
    steady = flow[:, first:]
    if steady.size == 0:
        return {**out, **off}
    reference = float(steady.mean())
    fraction = min(_DEFAULTS.throughput_fraction, 0.8 * float(steady.min()) / reference)
    if fraction < 0.2:
        return {**out, **off}
    return {**out, "reference_outflow": round(reference, 1), "throughput_after": after,
            "throughput_fraction": round(fraction, 3)}
