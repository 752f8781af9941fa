"""Regenerate the rendered frames of docs/rendering.md: one per family, while a fault window is open.

    python benchmarks/render_frames.py [--out docs/images]

Each scenario runs its own default fault schedule with no recovery controller (``control.actions =
"never"``) from a fixed seed, picked so that a fault with a place on the map (a stalled vehicle, a
failed light) starts early in the episode; the frame is taken ``AFTER`` s after the first recovery
window opened while such a fault is active (at the latest when the episode ends). Needs Pillow (the
``agents`` extra) to write the PNGs; the frames themselves are numpy only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mixedautonomy_env as ma
from mixedautonomy_env.render import UNPLACED, overlay

FRAMES = {  # scenario: seed (its default faults: see configs/families/*.toml)
    "figure_eight_1": 0,  # a stall at 22.8 s
    "merge_1": 0,  # a stall on the highway at 183 s
    "grid_0": 8,  # a signal failure at 142.8 s (then a demand surge)
    "bottleneck_1": 0,  # a stall on edge 4 at 119 s
}
AFTER = 6.0  # s after the window opened


def frame(scenario: str, seed: int):
    """The frame, its episode time and the active faults' kinds."""
    env = ma.parallel_env(scenario, render_mode="rgb_array", control={"actions": "never"})
    try:
        env.reset(seed=seed)
        since = None
        while env.agents:
            env.step({})
            info = overlay(env)
            placed = [m for m in info.faults if m.kind not in UNPLACED]
            if since is None and info.window_opened is not None and placed:
                since = info.time
            if since is not None and info.time >= since + AFTER:
                break
        return env.render(), overlay(env)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> None:
    from PIL import Image

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for scenario, seed in FRAMES.items():
        img, info = frame(scenario, seed)
        path = args.out / f"render_{scenario}.png"
        Image.fromarray(img).save(path, optimize=True)  # lossless: flat colours compress to ~10 kB
        faults = ", ".join(m.kind for m in info.faults) or "none"
        print(f"{path}: seed {seed}, t = {info.time:.1f} s, window open since {info.window_opened}, "
              f"faults {faults}, {path.stat().st_size / 1024:.0f} kB")


if __name__ == "__main__":
    main()
