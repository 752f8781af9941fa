"""The bottleneck's meter rule over a grid of its parameters: recovered share per seed and point.

    python benchmarks/meter_rules.py --scenario bottleneck_unseen --seeds 0-9 \
        --close 6,10,14 --red 4,8,16,60 --green 2,6,12 --out FILE.jsonl

Each point is :class:`mixedautonomy_env.experts.BottleneckExpert` with ``meter_close_mps`` (the
meter closes below this mean speed after the first drop, m/s), ``meter_red_s`` (its longest red, s)
and ``meter_green_s`` (its shortest green, s) from the lists - ``meter_open_mps`` max(15, close + 2)
- on the evaluation protocol (default faults, the paper's sensor noise, the gate); the no-recovery
reference is each seed's ``actions = "never"`` run. Writes one JSON line per seed and point (the
point, seed, ``fault_delay_vh``, recovered share) and one with each point's mean share. Tuning seeds
only (never 1000-1049 or 10000+). A bottleneck_unseen episode takes about 1.5 CPU-s.
"""

from __future__ import annotations

import argparse
import itertools
import json

import mixedautonomy_env as ma
from mixedautonomy_env.experts import BottleneckExpert, BottleneckParams
from mixedautonomy_env.protocol import evaluation_overrides, run_episode


def _delay(scenario: str, seed: int, params: BottleneckParams | None) -> float:
    """``fault_delay_vh`` of one evaluation episode: no recovery (None) or the meter rule."""
    gate = "never" if params is None else "on_faults"
    env = ma.parallel_env(scenario, **evaluation_overrides(scenario, actions=gate))
    try:
        c = env.config.control
        policy = None if params is None else BottleneckExpert(params, c.max_accel, c.max_decel)
        return float(run_episode(env, policy, seed)["fault_delay_vh"])
    finally:
        env.close()


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",")]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="bottleneck_unseen")
    p.add_argument("--seeds", default="0-9", help="first-last (tuning seeds)")
    p.add_argument("--close", type=_floats, default=[6.0, 10.0, 14.0])
    p.add_argument("--red", type=_floats, default=[4.0, 8.0, 16.0, 60.0])
    p.add_argument("--green", type=_floats, default=[2.0, 6.0, 12.0])
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    first, last = (int(x) for x in args.seeds.split("-"))
    seeds = range(first, last + 1)
    with open(args.out, "a") as f:
        none = {s: _delay(args.scenario, s, None) for s in seeds}
        for s in seeds:
            f.write(json.dumps({"scenario": args.scenario, "params": None, "seed": s, "delay": none[s]}) + "\n")
        for close, red, green in itertools.product(args.close, args.red, args.green):
            params = {"meter_close_mps": close, "meter_open_mps": max(15.0, close + 2), "meter_red_s": red,
                      "meter_green_s": green}
            shares = []
            for s in seeds:
                delay = _delay(args.scenario, s, BottleneckParams(**params))
                shares.append(1.0 - delay / none[s])
                f.write(json.dumps({"scenario": args.scenario, "params": params, "seed": s, "delay": delay,
                                    "share": shares[-1]}) + "\n")
            f.write(json.dumps({"scenario": args.scenario, "params": params, "mean_share": sum(shares) / len(shares)})
                    + "\n")
            f.flush()
            print(params, f"mean share {sum(shares) / len(shares):+.3f}", flush=True)


if __name__ == "__main__":
    main()
