"""Top-down RGB pictures of the simulation in numpy, no display needed.

Lanes are grey; humans are white to red (fast to stopped); CAVs are cyan to blue (fast to stopped);
each light's stop lines show its signal colour. A frame can get a coloured border (e.g. red while a
fault window is open).
"""

from __future__ import annotations

import numpy as np

from mixedautonomy_env.kernel import NetworkInfo

BACKGROUND = (24, 28, 32)
LANE = (90, 94, 100)
SIGNAL = {"G": (40, 200, 70), "g": (40, 200, 70), "y": (240, 200, 40), "Y": (240, 200, 40),
          "r": (220, 40, 40), "R": (220, 40, 40)}


class Renderer:
    """Draws frames of one network; the lane picture is built once."""

    def __init__(self, lane_shapes: dict[str, list[tuple[float, float]]], info: NetworkInfo,
                 width: int = 640, margin: int = 12, min_height: int = 160) -> None:
        points = np.array([p for shape in lane_shapes.values() for p in shape], float)
        lo, hi = points.min(axis=0), points.max(axis=0)
        span = np.maximum(hi - lo, 1.0)
        self.scale = (width - 2 * margin) / span[0] if span[0] >= span[1] else (width - 2 * margin) / span[1]
        size = np.ceil(span * self.scale).astype(int) + 2 * margin
        self.width, self.height = int(size[0]), max(int(size[1]), min_height)
        self.origin = lo - np.array([0.0, (self.height - size[1]) / 2 / self.scale])  # centre thin networks
        self.margin = margin
        self.base = np.empty((self.height, self.width, 3), np.uint8)
        self.base[:] = BACKGROUND
        for lane, shape in lane_shapes.items():
            self._polyline(self.base, shape, LANE, radius=1 if lane.startswith(":") else 2)
        # stop line of each light's link: the end of its incoming lane
        self._stops = {
            tl: [self._pixel(lane_shapes[lane][-1]) if lane in lane_shapes else None for lane, _ in links]
            for tl, links in info.light_links.items()
        }
        self._lights = info.lights

    def _pixel(self, p: tuple[float, float]) -> tuple[int, int]:
        x = (p[0] - self.origin[0]) * self.scale + self.margin
        y = (p[1] - self.origin[1]) * self.scale + self.margin
        return int(round(self.height - 1 - y)), int(round(x))

    def _dot(self, img: np.ndarray, rc: tuple[int, int], colour, radius: int) -> None:
        r, c = rc
        r0, r1 = max(r - radius, 0), min(r + radius + 1, self.height)
        c0, c1 = max(c - radius, 0), min(c + radius + 1, self.width)
        if r0 < r1 and c0 < c1:
            img[r0:r1, c0:c1] = colour

    def _polyline(self, img: np.ndarray, shape, colour, radius: int) -> None:
        for a, b in zip(shape[:-1], shape[1:]):
            pa, pb = np.array(self._pixel(a)), np.array(self._pixel(b))
            n = int(np.abs(pb - pa).max()) + 1
            for t in np.linspace(0.0, 1.0, n):
                self._dot(img, tuple(np.round(pa + t * (pb - pa)).astype(int)), colour, radius)

    def draw(self, vehicles: dict, light_states: tuple[str, ...], border: tuple[int, int, int] | None = None
             ) -> np.ndarray:
        """One frame (H, W, 3) uint8 from ``vehicles`` (ids, xy, speed, type) and the light states."""
        img = self.base.copy()
        for tl, state in zip(self._lights, light_states):
            for rc, signal in zip(self._stops[tl], state):
                if rc is not None:
                    self._dot(img, rc, SIGNAL.get(signal, LANE), 2)
        for (x, y), v, vtype in zip(vehicles["xy"], vehicles["speed"], vehicles["type"]):
            self._dot(img, self._pixel((x, y)), _vehicle_colour(vtype, v), 3)
        if border is not None:
            img[:4], img[-4:], img[:, :4], img[:, -4:] = border, border, border, border
        return img


def _vehicle_colour(vtype: str, speed: float) -> tuple[int, int, int]:
    f = float(np.clip(speed / 30.0, 0.0, 1.0))  # 0 stopped .. 1 fast
    if vtype == "cav":
        return int(20 + 60 * f), int(60 + 170 * f), int(200 + 55 * f)
    return 255, int(60 + 195 * f), int(60 + 195 * f)
