"""Probe: does SUMO's saved state continue a run exactly? (a pre-fault state cache would need it)

Runs a nominal (no env, no commands) libsumo simulation of SCENARIO's network and demand for
``2 * AT`` steps, saving SUMO's state after step AT, then starts SUMO again from that state file and
runs AT steps. Prints the first step at which any vehicle's speed (m/s) or lane position (m)
differs between the two, or that they are identical. Extra SUMO options (such as
``--save-state.rng true --save-state.precision 17``) are passed to both runs.

Usage: ``python benchmarks/state_probe.py [--scenario bottleneck_2] [--at 400] [-- SUMO OPTIONS]``
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import libsumo

import mixedautonomy_env as ma

Rows = list[dict[str, tuple[float, float]]]


def sumo_args(scenario: str, seed: int) -> list[str]:
    """The env's SUMO command line for ``scenario`` and SUMO seed ``seed`` (files written by a reset)."""
    env = ma.parallel_env(scenario, sumo={"emissions": False})
    env.reset(seed=seed)
    args = env.unwrapped.sumo_args(seed)
    env.close()
    return args


def run(args: list[str], steps: int, record_from: int, save: Path | None = None, at: int = 0) -> Rows:
    """Step SUMO ``steps`` times; return each vehicle's (speed, lane position) after every step past
    ``record_from``; save the state to ``save`` after step ``at``."""
    libsumo.start(["sumo", *args])
    rows: Rows = []
    for t in range(1, steps + 1):
        libsumo.simulationStep()
        if save is not None and t == at:
            libsumo.simulation.saveState(str(save))
        if t > record_from:
            rows.append({v: (libsumo.vehicle.getSpeed(v), libsumo.vehicle.getLanePosition(v))
                         for v in libsumo.vehicle.getIDList()})
    libsumo.close()
    return rows


def first_difference(a: Rows, b: Rows) -> int | None:
    """Index of the first step whose vehicles or values differ, or None."""
    return next((k for k, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="bottleneck_2")
    parser.add_argument("--at", type=int, default=400, help="save the state after this step")
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("sumo", nargs="*", help="extra SUMO options for both runs (after --)")
    opts = parser.parse_args()
    args = sumo_args(opts.scenario, opts.seed) + opts.sumo
    with tempfile.TemporaryDirectory() as tmp:
        state = Path(tmp) / "state.xml"
        whole = run(args, 2 * opts.at, opts.at, state, opts.at)
        loaded = run([*args, "--load-state", str(state)], opts.at, 0)
    k = first_difference(whole, loaded)
    extra = " ".join(opts.sumo) or "SUMO's defaults"
    if k is None:
        print(f"{opts.scenario}, {extra}: identical over {len(whole)} steps after loading")
        return
    diff = [v for v in whole[k] if loaded[k].get(v) != whole[k][v]]
    print(f"{opts.scenario}, {extra}: first difference {k + 1} step(s) after loading, {len(diff)} vehicle(s), "
          f"e.g. {diff[0]}: {whole[k].get(diff[0])} vs {loaded[k].get(diff[0])}")


if __name__ == "__main__":
    main()
