"""Would a meter win back the bottleneck's capacity drop? A feasibility probe, not a suite feature.

    python benchmarks/meter_emulation.py --scenario bottleneck_1 --seeds 0-5 [--edge 3] [--sense 4]
        [--hi 14] [--lo 8] [--faults FILE.json] [--out FILE.jsonl]

Suite v5's bottleneck CAVs (10-15%, humans changing lanes) cannot hold the inflow to the merges:
held CAVs are passed (``docs/suite_v5.md``). This probe asks whether infrastructure could: while a
recovery window is open it emulates a stop line across every lane at the end of ``--edge`` with SUMO
stops (the front vehicle of each lane that can still stop at its own ``decel`` is given a stop 1 m
before the edge's end), closed while more than ``--hi`` vehicles are on the ``--sense`` edges
(``+``-joined) and opened again below ``--lo`` (bang-bang occupancy control, a fast-updating
ALINEA; Flow's ALINEA meter uses n_crit 8, K 20, 15-s updates). Both runs of a seed are the
evaluation protocol with the gate shut (``actions = "never"``), so the only difference is the
emulated meter; the recovered share is 1 - delay(meter) / delay(none) of ``fault_delay_vh``.

It drives libsumo directly beside the env (the env's simulation must be in this process), so it
is a probe only: a suite meter would be a traffic-light agent in the network. Tuning seeds only.
"""

from __future__ import annotations

import argparse
import json
import logging

import libsumo as ts
import numpy as np

import mixedautonomy_env as ma
from mixedautonomy_env.config import merge_tables
from mixedautonomy_env.protocol import PAPER_NOISE, evaluation_overrides

logger = logging.getLogger(__name__)


def _hold(edge: str, held: set[str]) -> None:
    """Give the front vehicle of each lane of ``edge`` that can still stop a stop at the lane's end."""
    length = ts.lane.getLength(f"{edge}_0")
    for index in range(ts.edge.getLaneNumber(edge)):
        ids = ts.lane.getLastStepVehicleIDs(f"{edge}_{index}")  # sorted by position, front last
        if held.intersection(ids):
            continue
        for vid in reversed(ids):
            v, decel = ts.vehicle.getSpeed(vid), ts.vehicle.getDecel(vid)
            if length - 1.0 - ts.vehicle.getLanePosition(vid) > v * v / (2 * decel) + 0.5:
                ts.vehicle.setStop(vid, edge, pos=length - 1.0, laneIndex=index, duration=1e5)
                held.add(vid)
                break


def _release(held: set[str]) -> None:
    for vid in held:
        if ts.vehicle.isStopped(vid):
            ts.vehicle.resume(vid)
        elif vid in ts.vehicle.getIDList():  # approaching its stop: cancel it (a stop of duration 0)
            ts.vehicle.setStop(vid, ts.vehicle.getRoadID(vid), pos=ts.lane.getLength(ts.vehicle.getLaneID(vid)) - 1.0,
                               laneIndex=ts.vehicle.getLaneIndex(vid), duration=0)
    held.clear()


def episode(env: ma.MixedAutonomyEnv, seed: int, meter: argparse.Namespace | None) -> dict:
    """One evaluation episode with no recovery, with the emulated meter if ``meter`` is given."""
    _, infos = env.reset(seed=seed)
    held: set[str] = set()
    closed, since = False, 0.0
    while env.agents:
        t, active = ts.simulation.getTime(), next(iter(infos.values()))["fault_active"]
        if meter is not None and active:
            n = sum(ts.edge.getLastStepVehicleNumber(e) for e in meter.sense.split("+"))
            if t - since >= 2.0 and ((not closed and n > meter.hi) or (closed and n < meter.lo)):
                closed, since = not closed, t
                if not closed:
                    _release(held)
            if closed:
                _hold(meter.edge, held)
        elif closed:
            closed = False
            _release(held)
        _, _, _, _, infos = env.step({})
    return dict(env.last_episode)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="bottleneck_1")
    ap.add_argument("--seeds", default="0-5", help="A-B or a comma list (tuning seeds only)")
    ap.add_argument("--edge", default="3", help="the edge whose end is the stop line")
    ap.add_argument("--sense", default="4", help="edges whose vehicle count closes the meter, +-joined")
    ap.add_argument("--hi", type=float, default=14.0, help="close above this many vehicles")
    ap.add_argument("--lo", type=float, default=8.0, help="open below this many vehicles")
    ap.add_argument("--faults", help="a JSON file with a fault list replacing the default schedule")
    ap.add_argument("--out", help="append per-seed records (JSON lines) here")
    args = ap.parse_args(argv)
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b) + 1)) if b else [int(s) for s in args.seeds.split(",")]
    overrides = evaluation_overrides(args.scenario, actions="never")
    if args.faults:
        with open(args.faults) as f:
            overrides = merge_tables(overrides, {"faults": json.load(f) + [
                {"kind": "sensor_noise", "duration": float("inf"), "sigma": PAPER_NOISE}]})
    env = ma.parallel_env(args.scenario, **overrides)
    shares = []
    for seed in seeds:
        none, metered = episode(env, seed, None), episode(env, seed, args)
        share = 1 - metered["fault_delay_vh"] / none["fault_delay_vh"]
        shares.append(share)
        row = {"scenario": args.scenario, "seed": seed, "edge": args.edge, "sense": args.sense, "hi": args.hi,
               "lo": args.lo, "faults": args.faults, "none_delay_vh": none["fault_delay_vh"],
               "meter_delay_vh": metered["fault_delay_vh"], "share": share, "none_outflow_vph": none["outflow_vph"],
               "meter_outflow_vph": metered["outflow_vph"], "twin_outflow_vph": none["twin_outflow_vph"],
               "crashes": [none["crashes"], metered["crashes"]]}
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
    print(f"share mean {np.mean(shares):.2f} median {np.median(shares):.2f} over {len(shares)} seeds")
    env.close()


if __name__ == "__main__":
    main()
