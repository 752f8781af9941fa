"""Top-down RGB pictures of the simulation in numpy, no display and no optional package needed.

A frame (H, W, 3) uint8 has three parts (docs/rendering.md shows one per family):

* a header strip: the scenario id and the clock (episode time, s) on the first line; the recovery
  window's state ("window open since 12.3 s (slow_vehicle)", or "no window") on the second; the
  active injected faults ("fault: stall human_4", or "no fault active") on the third;
* the map: grey lanes on a light ground; humans as discs and CAVs as larger diamonds, both with a
  dark outline and filled with their speed on a viridis colour map (dark purple = stopped, yellow =
  the network's top speed); each light's stop lines as short bars across the lane, in the signal's
  colour (green, yellow, red); the target of an active fault (a vehicle, a light, a blocked lane)
  circled by a magenta ring with its kind ("stall", "hard_brake", "signal_failure", ...) beside it;
* a footer strip: the legend of those shapes and the speed colour bar with its scale in m/s.

Text is drawn with a built-in 5x7 bitmap font (numpy only), so frames are the same on every machine.
Same state, same frame: drawing reads the simulation and never changes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mixedautonomy_env.kernel import NetworkInfo

BACKGROUND = (246, 246, 243)  # the map's ground
LANE = (184, 187, 193)
STRIP = (228, 231, 236)  # header and footer
INK = (24, 28, 33)  # text and outlines
MUTED = (105, 110, 118)  # text of "nothing happening"
FAULT = (214, 0, 170)  # magenta: fault markers, their labels, an open window
LABEL_BOX = (255, 255, 255)
SIGNAL = {"G": (0, 170, 70), "g": (0, 170, 70), "y": (245, 185, 0), "Y": (245, 185, 0),
          "u": (245, 130, 0), "r": (220, 30, 30), "R": (220, 30, 30), "s": (220, 30, 30)}
SIGNAL_OFF = (150, 150, 150)  # "o"/"O" (off) and anything else

# matplotlib's viridis at 0, 0.1, ..., 1 (perceptually uniform, readable in grey and by colour-blind eyes)
_VIRIDIS = np.array([(68, 1, 84), (72, 36, 117), (65, 68, 135), (53, 95, 141), (42, 120, 142), (33, 145, 140),
                     (34, 168, 132), (68, 191, 112), (122, 209, 81), (189, 223, 38), (253, 231, 37)], float)
SPEED_MAP = np.stack([np.interp(np.linspace(0, 1, 256), np.linspace(0, 1, len(_VIRIDIS)), _VIRIDIS[:, k])
                      for k in range(3)], axis=1).round().astype(np.uint8)  # 256 x 3

UNPLACED = ("demand_surge", "sensor_noise")  # fault kinds with no place on the map (named in the header only)
TEXT_SCALE = 2  # font pixels per glyph pixel
_PAD = 8  # px around the strips' text
_LINE = 9 * TEXT_SCALE + 4  # px per line of text
HEADER_LINES, FOOTER_LINES = 3, 2


def speed_colour(speed, top: float) -> np.ndarray:
    """Colours (..., 3) uint8 of speeds (m/s) on the speed map: 0 (stopped) .. ``top`` and above."""
    f = np.clip(np.asarray(speed, float) / top, 0.0, 1.0)
    return SPEED_MAP[np.round(f * 255).astype(int)]


# -- the frame's facts beyond the vehicles and lights ---------------------------------------------
@dataclass(frozen=True)
class Marker:
    """One active fault to mark: its kind, target (vehicle id, light id, lane id, or a description
    such as "all vehicles") and start (s after the episode start)."""

    kind: str
    target: str
    start: float


@dataclass(frozen=True)
class Overlay:
    """What the header says and the map marks: the scenario, the clock (s; None: not shown), the
    active faults, the open recovery window's start and cause (None: none open) and the last closed
    window's close time (None: none closed yet)."""

    scenario: str = ""
    time: float | None = None
    faults: tuple[Marker, ...] = ()
    window_opened: float | None = None
    window_cause: str = ""
    last_closed: float | None = None


def overlay(env: Any) -> Overlay:
    """The :class:`Overlay` of an env's current step, from its read-only views (config, episode_step,
    injection_log, recovery_windows): a fault is active from its start record until its end record."""
    log = env.injection_log
    ended = {(i.kind, i.start, i.target) for i in log if i.detail != "start"}
    faults = tuple(Marker(i.kind, i.target, i.start) for i in log
                   if i.detail == "start" and (i.kind, i.start, i.target) not in ended)
    windows = env.recovery_windows
    open_ = windows[-1] if windows and windows[-1].closed is None else None
    closed = [w.closed for w in windows if w.closed is not None]
    return Overlay(env.config.id, env.episode_step * env.config.step_length, faults,
                   open_.opened if open_ else None, open_.cause if open_ else "", closed[-1] if closed else None)


# -- shapes (pixel offsets around a centre) ---------------------------------------------------------
def _disc(radius: float, inner: float | None = None) -> np.ndarray:
    n = math.ceil(radius)
    dr, dc = np.mgrid[-n:n + 1, -n:n + 1]
    d2 = dr**2 + dc**2
    keep = (d2 <= radius**2) & (d2 > (inner**2 if inner is not None else -1))
    return np.stack([dr[keep], dc[keep]], axis=1)


def _diamond(radius: int) -> np.ndarray:
    dr, dc = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    keep = np.abs(dr) + np.abs(dc) <= radius
    return np.stack([dr[keep], dc[keep]], axis=1)


HUMAN_FILL, HUMAN_EDGE = _disc(3.2), _disc(4.3)
CAV_FILL, CAV_EDGE = _diamond(4), _diamond(6)
RING = _disc(11.0, 8.4)


class Renderer:
    """Draws frames of one network; the lanes, the strips and the legend are drawn once (``base``)."""

    def __init__(self, lane_shapes: dict[str, list[tuple[float, float]]], info: NetworkInfo,
                 width: int = 640, margin: int = 12, min_height: int = 160) -> None:
        points = np.array([p for shape in lane_shapes.values() for p in shape], float)
        lo, hi = points.min(axis=0), points.max(axis=0)
        span = np.maximum(hi - lo, 1.0)
        self.scale = (width - 2 * margin) / span[0] if span[0] >= span[1] else (width - 2 * margin) / span[1]
        size = np.ceil(span * self.scale).astype(int) + 2 * margin
        self.width, self.map_height = int(size[0]), max(int(size[1]), min_height)
        self.origin = lo - np.array([0.0, (self.map_height - size[1]) / 2 / self.scale])  # centre thin networks
        self.margin = margin
        self.top = _PAD + HEADER_LINES * _LINE  # first row of the map
        self.height = self.top + self.map_height + _PAD + FOOTER_LINES * _LINE
        roads = [lane.max_speed for name, lane in info.lanes.items() if not name.startswith(":")]
        self.top_speed = 5.0 * math.ceil(max(roads, default=30.0) / 5.0)  # the colour bar's end, m/s
        self._lanes = lane_shapes
        self._lights = info.lights
        self._bars = self._signal_bars(lane_shapes, info)
        self.base = np.empty((self.height, self.width, 3), np.uint8)
        self.base[:] = STRIP
        self.base[self.top:self.top + self.map_height] = BACKGROUND
        self.base[self.top - 1] = self.base[self.top + self.map_height] = LANE
        plane = self._map(self.base)
        for lane, shape in lane_shapes.items():
            self._polyline(plane, shape, LANE, radius=1 if lane.startswith(":") else 2)
        self._legend(self.base)

    # -- geometry ----------------------------------------------------------------------------------
    def _map(self, img: np.ndarray) -> np.ndarray:
        return img[self.top:self.top + self.map_height]

    def _pixels(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map rows and columns (int arrays) of positions ``xy`` (N, 2) in m."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        x = (xy[:, 0] - self.origin[0]) * self.scale + self.margin
        y = (xy[:, 1] - self.origin[1]) * self.scale + self.margin
        return np.round(self.map_height - 1 - y).astype(int), np.round(x).astype(int)

    def _pixel(self, p: tuple[float, float]) -> tuple[int, int]:
        r, c = self._pixels(np.array([p]))
        return int(r[0]), int(c[0])

    @staticmethod
    def _stamp(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: np.ndarray, colour) -> None:
        """Paint ``shape`` (K, 2 offsets) at each (row, col); ``colour`` is (3,) or one per centre (N, 3)."""
        if not len(rows):
            return
        rr = rows[:, None] + shape[None, :, 0]
        cc = cols[:, None] + shape[None, :, 1]
        ok = (rr >= 0) & (rr < img.shape[0]) & (cc >= 0) & (cc < img.shape[1])
        colour = np.asarray(colour, np.uint8)
        if colour.ndim == 2:
            colour = np.broadcast_to(colour[:, None, :], (*rr.shape, 3))[ok]
        img[rr[ok], cc[ok]] = colour

    def _dot(self, img: np.ndarray, rc: tuple[int, int], colour, radius: int) -> None:
        r, c = rc
        r0, r1 = max(r - radius, 0), min(r + radius + 1, img.shape[0])
        c0, c1 = max(c - radius, 0), min(c + radius + 1, img.shape[1])
        if r0 < r1 and c0 < c1:
            img[r0:r1, c0:c1] = colour

    def _polyline(self, img: np.ndarray, shape, colour, radius: int) -> None:
        for a, b in zip(shape[:-1], shape[1:]):
            pa, pb = np.array(self._pixel(a)), np.array(self._pixel(b))
            n = int(np.abs(pb - pa).max()) + 1
            for t in np.linspace(0.0, 1.0, n):
                self._dot(img, tuple(np.round(pa + t * (pb - pa)).astype(int)), colour, radius)

    def _signal_bars(self, lane_shapes, info: NetworkInfo) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        """(light index, link index, outline pixels, bar pixels) of every signal link: a bar 3 px deep
        across the end of its incoming lane (split side by side where a lane has several links)."""
        per_lane: dict[str, list[tuple[int, int]]] = {}
        for i, tl in enumerate(info.lights):
            for k, (lane, _) in enumerate(info.light_links.get(tl, ())):
                if lane in lane_shapes and len(lane_shapes[lane]) >= 2:
                    per_lane.setdefault(lane, []).append((i, k))
        bars = []
        for lane, links in per_lane.items():
            shape = np.array(lane_shapes[lane][-2:], float)
            r, c = self._pixels(shape)
            end = np.array([r[1], c[1]], float)
            d = end - np.array([r[0], c[0]], float)
            d = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else np.array([0.0, 1.0])
            n = np.array([-d[1], d[0]])
            across = max(9.0, 3.0 * len(links))
            for j, (i, k) in enumerate(links):
                lo = -across / 2 + j * across / len(links)
                inner = _rect(end, d, n, (0.0, 2.0), (lo, lo + across / len(links) - 1.0))
                outer = _rect(end, d, n, (-1.0, 3.0), (lo - 1.0, lo + across / len(links)))
                inner, outer = (_inside(px, self.map_height, self.width) for px in (inner, outer))
                bars.append((i, k, outer, inner))
        return bars

    # -- drawing ---------------------------------------------------------------------------------------
    def draw(self, vehicles: dict, light_states: tuple[str, ...], info: Overlay | None = None) -> np.ndarray:
        """One frame (H, W, 3) uint8 from ``vehicles`` (ids, xy, speed, type), the light states and the
        header's and markers' facts (``info``; None: an empty header)."""
        info = info if info is not None else Overlay()
        img = self.base.copy()
        plane = self._map(img)
        ids = list(vehicles["ids"])
        rows, cols = self._pixels(vehicles["xy"])
        for marker in info.faults:  # a blocked lane is drawn under the traffic
            if marker.target in self._lanes and marker.kind == "lane_block":
                self._polyline(plane, self._lanes[marker.target], FAULT, radius=2)
        cav = np.array([t == "cav" for t in vehicles["type"]], bool)
        colours = speed_colour(vehicles["speed"], self.top_speed)
        for group, fill, edge in ((~cav, HUMAN_FILL, HUMAN_EDGE), (cav, CAV_FILL, CAV_EDGE)):
            self._stamp(plane, rows[group], cols[group], edge, INK)
            self._stamp(plane, rows[group], cols[group], fill, colours[group])
        for _, _, outer, _ in self._bars:  # over the traffic: a waiting vehicle stands at its stop line
            plane[outer[:, 0], outer[:, 1]] = INK
        for i, k, _, inner in self._bars:
            state = light_states[i] if i < len(light_states) else ""
            plane[inner[:, 0], inner[:, 1]] = SIGNAL.get(state[k], SIGNAL_OFF) if k < len(state) else SIGNAL_OFF
        labels = []
        for marker in info.faults:
            where = self._marker_place(marker, ids, rows, cols)
            if where is not None:
                self._stamp(plane, np.array([where[0]]), np.array([where[1]]), RING, FAULT)
                labels.append((where, marker.kind))
        for (r, c), text in labels:  # labels over every ring
            w, h = text_size(text)
            x = c + 13 if c + 13 + w < self.width else c - 13 - w
            y = min(max(r - h // 2, 2), self.map_height - h - 2)
            plane[max(y - 2, 0):y + h + 2, max(x - 2, 0):x + w + 2] = LABEL_BOX
            draw_text(plane, x, y, text, FAULT)
        self._header(img, info)
        return img

    def _marker_place(self, marker: Marker, ids: list[str], rows, cols) -> tuple[int, int] | None:
        """Map pixel of a fault's target: its vehicle, its light's stop lines, its lane's middle; None
        for faults with no place (sensor noise, demand surges) or a target not in the picture."""
        if marker.target in ids:
            j = ids.index(marker.target)
            return int(rows[j]), int(cols[j])
        if marker.target in self._lights:
            i = self._lights.index(marker.target)
            px = [inner for li, _, _, inner in self._bars if li == i]
            if px:
                centre = np.concatenate(px).mean(axis=0)
                return int(round(centre[0])), int(round(centre[1]))
        if marker.target in self._lanes and marker.kind == "lane_block":
            shape = self._lanes[marker.target]
            return self._pixel(shape[len(shape) // 2] if len(shape) > 2 else
                               tuple(np.mean(np.array(shape, float), axis=0)))
        return None

    def _header(self, img: np.ndarray, info: Overlay) -> None:
        y = _PAD // 2 + 2
        draw_text(img, _PAD, y, info.scenario, INK)
        if info.time is not None:
            clock = f"t = {info.time:.1f} s"
            draw_text(img, self.width - _PAD - text_size(clock)[0], y, clock, INK)
        if info.window_opened is not None:
            cause = f" ({info.window_cause})" if info.window_cause else ""
            draw_text(img, _PAD, y + _LINE, f"window open since {info.window_opened:.1f} s{cause}", FAULT)
        elif info.last_closed is not None:
            draw_text(img, _PAD, y + _LINE, f"no window (last closed at {info.last_closed:.1f} s)", MUTED)
        else:
            draw_text(img, _PAD, y + _LINE, "no window", MUTED)
        if info.faults:  # the ones marked on the map first; sensor noise (on all vehicles) last, by kind alone
            faults = sorted(info.faults, key=lambda m: (m.kind in UNPLACED, m.start))
            parts = [m.kind if m.kind == "sensor_noise" or not m.target else f"{m.kind} {m.target}" for m in faults]
            text = ("fault: " if len(parts) == 1 else "faults: ") + ", ".join(parts)
            draw_text(img, _PAD, y + 2 * _LINE, _fit(text, self.width - 2 * _PAD), FAULT)
        else:
            draw_text(img, _PAD, y + 2 * _LINE, "no fault active", MUTED)

    def _legend(self, img: np.ndarray) -> None:
        """The footer: shapes on the first line, the speed colour bar on the second."""
        y = self.top + self.map_height + _PAD // 2 + 2
        mid = (y + 9 * TEXT_SCALE // 2 - 2) * np.ones(1, int)
        mid_colour = SPEED_MAP[[160]]
        x = _PAD + 5
        self._stamp(img, mid, np.array([x]), HUMAN_EDGE, INK)
        self._stamp(img, mid, np.array([x]), HUMAN_FILL, mid_colour)
        x = draw_text(img, x + 10, y, "human", INK) + 22
        self._stamp(img, mid, np.array([x]), CAV_EDGE, INK)
        self._stamp(img, mid, np.array([x]), CAV_FILL, mid_colour)
        x = draw_text(img, x + 12, y, "CAV", INK) + 24
        self._stamp(img, mid, np.array([x + 4]), RING, FAULT)
        x = draw_text(img, x + 19, y, "fault (its kind)", INK) + 20
        if self._bars:
            for colour in (SIGNAL["G"], SIGNAL["y"], SIGNAL["r"]):
                img[mid[0] - 5:mid[0] + 6, x:x + 6] = INK
                img[mid[0] - 4:mid[0] + 5, x + 1:x + 5] = colour
                x += 8
            draw_text(img, x + 4, y, "signal", INK)
        y += _LINE
        x = draw_text(img, _PAD, y, "speed 0", INK) + 8
        bar = max(120, min(300, self.width - x - 200))
        img[y - 1:y + 9 * TEXT_SCALE + 1, x - 1:x + bar + 1] = INK
        img[y:y + 9 * TEXT_SCALE, x:x + bar] = SPEED_MAP[np.linspace(0, 255, bar).round().astype(int)][None]
        draw_text(img, x + bar + 8, y, f"{self.top_speed:g} m/s", INK)


def _inside(px: np.ndarray, height: int, width: int) -> np.ndarray:
    """The pixels of ``px`` (K, 2) inside a height x width picture."""
    return px[(px[:, 0] >= 0) & (px[:, 0] < height) & (px[:, 1] >= 0) & (px[:, 1] < width)]


def _rect(end: np.ndarray, d: np.ndarray, n: np.ndarray, along: tuple[float, float],
          across: tuple[float, float]) -> np.ndarray:
    """Unique integer pixels of the rectangle ``end + a*d + b*n`` for a, b in the given ranges."""
    a = np.arange(along[0], along[1] + 0.01, 0.5)
    b = np.arange(across[0], across[1] + 0.01, 0.5)
    pts = end[None, None, :] + a[:, None, None] * d + b[None, :, None] * n
    return np.unique(np.round(pts.reshape(-1, 2)).astype(int), axis=0)


# -- a 5x7 bitmap font (two descender rows), drawn by hand for this module ---------------------------
_GLYPHS = {
    " ": "", "0": ".###. #...# #..## #.#.# ##..# #...# .###.", "1": "..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###.",
    "2": ".###. #...# ....# ...#. ..#.. .#... #####", "3": "##### ...#. ..#.. ...#. ....# #...# .###.",
    "4": "...#. ..##. .#.#. #..#. ##### ...#. ...#.", "5": "##### #.... ####. ....# ....# #...# .###.",
    "6": "..##. .#... #.... ####. #...# #...# .###.", "7": "##### ....# ...#. ..#.. .#... .#... .#...",
    "8": ".###. #...# #...# .###. #...# #...# .###.", "9": ".###. #...# #...# .#### ....# ...#. .##..",
    "A": ".###. #...# #...# ##### #...# #...# #...#", "B": "####. #...# #...# ####. #...# #...# ####.",
    "C": ".###. #...# #.... #.... #.... #...# .###.", "D": "###.. #..#. #...# #...# #...# #..#. ###..",
    "E": "##### #.... #.... ####. #.... #.... #####", "F": "##### #.... #.... ####. #.... #.... #....",
    "G": ".###. #...# #.... #.### #...# #...# .####", "H": "#...# #...# #...# ##### #...# #...# #...#",
    "I": ".###. ..#.. ..#.. ..#.. ..#.. ..#.. .###.", "J": "..### ...#. ...#. ...#. ...#. #..#. .##..",
    "K": "#...# #..#. #.#.. ##... #.#.. #..#. #...#", "L": "#.... #.... #.... #.... #.... #.... #####",
    "M": "#...# ##.## #.#.# #.#.# #...# #...# #...#", "N": "#...# #...# ##..# #.#.# #..## #...# #...#",
    "O": ".###. #...# #...# #...# #...# #...# .###.", "P": "####. #...# #...# ####. #.... #.... #....",
    "Q": ".###. #...# #...# #...# #.#.# #..#. .##.#", "R": "####. #...# #...# ####. #.#.. #..#. #...#",
    "S": ".#### #.... #.... .###. ....# ....# ####.", "T": "##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",
    "U": "#...# #...# #...# #...# #...# #...# .###.", "V": "#...# #...# #...# #...# #...# .#.#. ..#..",
    "W": "#...# #...# #...# #.#.# #.#.# #.#.# .#.#.", "X": "#...# #...# .#.#. ..#.. .#.#. #...# #...#",
    "Y": "#...# #...# .#.#. ..#.. ..#.. ..#.. ..#..", "Z": "##### ....# ...#. ..#.. .#... #.... #####",
    "a": "..... ..... .###. ....# .#### #...# .####", "b": "#.... #.... #.##. ##..# #...# #...# ####.",
    "c": "..... ..... .###. #.... #.... #...# .###.", "d": "....# ....# .##.# #..## #...# #...# .####",
    "e": "..... ..... .###. #...# ##### #.... .###.", "f": "..##. .#..# .#... ###.. .#... .#... .#...",
    "g": "..... ..... .#### #...# #...# #...# .#### ....# .###.",
    "h": "#.... #.... #.##. ##..# #...# #...# #...#", "i": "..#.. ..... .##.. ..#.. ..#.. ..#.. .###.",
    "j": "...#. ..... ..##. ...#. ...#. ...#. ...#. #..#. .##..",
    "k": "#.... #.... #..#. #.#.. ##... #.#.. #..#.", "l": ".##.. ..#.. ..#.. ..#.. ..#.. ..#.. .###.",
    "m": "..... ..... ##.#. #.#.# #.#.# #.#.# #.#.#", "n": "..... ..... #.##. ##..# #...# #...# #...#",
    "o": "..... ..... .###. #...# #...# #...# .###.",
    "p": "..... ..... ####. #...# #...# #...# ####. #.... #....",
    "q": "..... ..... .#### #...# #...# #...# .#### ....# ....#",
    "r": "..... ..... #.##. ##..# #.... #.... #....", "s": "..... ..... .###. #.... .###. ....# ####.",
    "t": ".#... .#... ###.. .#... .#... .#..# ..##.", "u": "..... ..... #...# #...# #...# #..## .##.#",
    "v": "..... ..... #...# #...# #...# .#.#. ..#..", "w": "..... ..... #...# #...# #.#.# #.#.# .#.#.",
    "x": "..... ..... #...# .#.#. ..#.. .#.#. #...#",
    "y": "..... ..... #...# #...# #...# #...# .#### ....# .###.",
    "z": "..... ..... ##### ...#. ..#.. .#... #####",
    ".": "..... ..... ..... ..... ..... .##.. .##..", ",": "..... ..... ..... ..... ..... .##.. .##.. ..#.. .#...",
    ":": "..... .##.. .##.. ..... .##.. .##.. .....", ";": "..... .##.. .##.. ..... .##.. .##.. ..#.. .#...",
    "-": "..... ..... ..... ##### ..... ..... .....", "_": "..... ..... ..... ..... ..... ..... ..... #####",
    "=": "..... ..... ##### ..... ##### ..... .....", "+": "..... ..#.. ..#.. ##### ..#.. ..#.. .....",
    "/": "....# ....# ...#. ..#.. .#... #.... #....", "\\": "#.... #.... .#... ..#.. ...#. ....# ....#",
    "(": "...#. ..#.. .#... .#... .#... ..#.. ...#.", ")": ".#... ..#.. ...#. ...#. ...#. ..#.. .#...",
    "[": ".###. .#... .#... .#... .#... .#... .###.", "]": ".###. ...#. ...#. ...#. ...#. ...#. .###.",
    "{": "...#. ..#.. ..#.. .#... ..#.. ..#.. ...#.", "}": ".#... ..#.. ..#.. ...#. ..#.. ..#.. .#...",
    "<": "...#. ..#.. .#... #.... .#... ..#.. ...#.", ">": ".#... ..#.. ...#. ....# ...#. ..#.. .#...",
    "%": "##... ##..# ...#. ..#.. .#... #..## ...##", "!": "..#.. ..#.. ..#.. ..#.. ..#.. ..... ..#..",
    "?": ".###. #...# ....# ...#. ..#.. ..... ..#..", "'": "..#.. ..#.. .#... ..... ..... ..... .....",
    '"': ".#.#. .#.#. ..... ..... ..... ..... .....", "#": ".#.#. .#.#. ##### .#.#. ##### .#.#. .#.#.",
    "*": "..... ..#.. #.#.# .###. #.#.# ..#.. .....", "|": "..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",
    "~": "..... ..... .#... #.#.# ...#. ..... .....", "^": "..#.. .#.#. #...# ..... ..... ..... .....",
    "&": ".##.. #..#. #.#.. .#... #.#.# #..#. .##.#", "@": ".###. #...# ....# .##.# #.#.# #.#.# .###.",
    "$": "..#.. .#### #.#.. .###. ..#.# ####. ..#..", "`": ".#... ..#.. ..... ..... ..... ..... .....",
}


def _font(scale: int) -> dict[str, np.ndarray]:
    """Each glyph as a (9 x scale, 5 x scale) bool mask."""
    out = {}
    for ch, rows in _GLYPHS.items():
        bits = np.zeros((9, 5), bool)
        for r, row in enumerate(rows.split()):
            bits[r] = [b == "#" for b in row]
        out[ch] = np.repeat(np.repeat(bits, scale, axis=0), scale, axis=1)
    return out


_FONT = _font(TEXT_SCALE)
_ADVANCE = 6 * TEXT_SCALE


def text_size(text: str) -> tuple[int, int]:
    """Width and height (px) of ``text`` drawn by :func:`draw_text`."""
    return max(len(text) * _ADVANCE - TEXT_SCALE, 0), 9 * TEXT_SCALE


def draw_text(img: np.ndarray, x: int, y: int, text: str, colour) -> int:
    """Draw ``text`` with its top-left corner at column ``x``, row ``y`` (clipped to ``img``); return
    the column after its end. Characters outside the font are drawn as "?"."""
    h, w = img.shape[:2]
    for ch in text:
        glyph = _FONT.get(ch, _FONT["?"])
        r0, c0 = max(y, 0), max(x, 0)
        r1, c1 = min(y + glyph.shape[0], h), min(x + glyph.shape[1], w)
        if r0 < r1 and c0 < c1:
            img[r0:r1, c0:c1][glyph[r0 - y:r1 - y, c0 - x:c1 - x]] = colour
        x += _ADVANCE
    return x


def _fit(text: str, width: int) -> str:
    """``text`` cut to ``width`` px, ending in "..." where cut."""
    n = (width + TEXT_SCALE) // _ADVANCE
    return text if len(text) <= n else text[:max(n - 3, 0)] + "..."
