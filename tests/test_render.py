"""rgb_array rendering: a top-down numpy picture, no display."""

from __future__ import annotations

import numpy as np

import mixedautonomy_env as ma
from mixedautonomy_env.render import BACKGROUND


def test_rgb_array_frames_show_vehicles_and_lights():
    env = ma.parallel_env("grid_0", horizon=30, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        empty = env.renderer
        for _ in range(20):
            env.step({})
        frame = env.render()
        assert empty is None and frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert (frame != BACKGROUND).any(axis=2).mean() > 0.01
        base = env.renderer.base
        changed = (frame != base).any(axis=2)
        assert changed.sum() > 50, "vehicles and signals are drawn over the lanes"
        assert (frame == (40, 200, 70)).all(axis=2).any(), "green signals are drawn"
    finally:
        env.close()


def test_render_without_mode_returns_none(make_env):
    env = make_env("merge_0", horizon=5)
    env.reset(seed=0)
    assert env.render() is None
