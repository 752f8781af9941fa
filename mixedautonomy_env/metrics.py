"""Per-episode metrics (ARCHITECTURE.md section 5). Names and units are part of the API.

Accumulated every env step after the warm-up and returned in ``infos[agent]["episode"]`` at the
episode's last step. CO2 and fuel are SUMO's own emission model totals (HBEFA4 by default) over the
episode, divided by the vehicle-kilometres SUMO counted on the same edges.
"""

from __future__ import annotations

import math

import numpy as np

from mixedautonomy_env.kernel import Snapshot

METRICS: dict[str, str] = {
    "crashes": "count",
    "inflow_vph": "veh/h",
    "outflow_vph": "veh/h",
    "throughput_efficiency": "outflow / inflow",
    "mean_speed_kmh": "km/h",
    "episode_return": "sum of team rewards",
    "ttr_s": "s (mean over closed windows)",
    "nsr": "count",
    "unrecovered": "count",
    "co2_g_per_km": "g/km",
    "fuel_ml_per_km": "ml/km",
    "speed_cv": "std / mean of speeds",
    "window_s": "s inside recovery windows (open ones to the horizon)",
    "twin_speed_gap_kmh": "km/h, mean over steps of max(twin - network mean speed, 0)",
}
EXTRA: dict[str, str] = {
    "departed": "vehicles that entered during the episode",
    "arrived": "vehicles that left during the episode",
    "detections": "fault events fired",
    "injected": "faults injected",
    "recovery_steps": "env steps under recovery control",
    "max_insertion_backlog": "vehicles waiting to enter, at most",
    "duration_s": "s simulated after the warm-up",
}
FUEL_DENSITY = {"petrol": 745.0, "diesel": 835.0}  # g/l


def fuel_density(emission_class: str) -> float:
    """Fuel density in g/l for a SUMO emission class (petrol unless the class names diesel)."""
    return FUEL_DENSITY["diesel" if "diesel" in emission_class.lower() else "petrol"]


class EpisodeMetrics:
    """Running sums of one episode."""

    def __init__(self, step_length: float, fuel_g_per_l: float) -> None:
        self._dt = step_length
        self._fuel_density = fuel_g_per_l
        self.reset()

    def reset(self) -> None:
        self.steps = 0
        self.ret = 0.0
        self.departed = self.arrived = self.crashes = self.detections = self.recovery_steps = 0
        self.backlog = 0
        self._n = 0
        self._sum = self._sum_sq = 0.0
        self._gap_sum, self._gap_steps = 0.0, 0

    def add(self, snap: Snapshot, reward: float, crashes: int, detections: int, under_control: bool,
            twin_gap: float | None = None) -> None:
        """One env step; ``twin_gap`` is max(twin - network mean speed, 0) in m/s (None: no twin)."""
        if twin_gap is not None:
            self._gap_sum += twin_gap
            self._gap_steps += 1
        self.steps += 1
        self.ret += reward
        self.departed += len(snap.departed)
        self.arrived += len(snap.arrived)
        self.crashes += crashes
        self.detections += detections
        self.recovery_steps += bool(under_control)
        self.backlog = max(self.backlog, snap.pending)
        v = snap.speed
        self._n += len(v)
        self._sum += float(v.sum())
        self._sum_sq += float(np.dot(v, v))

    def summary(self, totals: dict[str, float], recovery: dict[str, float | None], injected: int
                ) -> dict[str, float | None]:
        """The episode's metrics; ``totals`` are SUMO's CO2/fuel (mg) and distance (m).

        A metric with no value in this episode (no inflow on the closed figure eight, no closed
        recovery window, no vehicle-km, no fault-free twin computed) is ``None``, never NaN: equal
        seeds give summaries that compare equal, and they serialise to JSON ``null``.
        ``recovery`` is :meth:`RecoveryTracker.summary` (ttr_s, nsr, unrecovered, window_s).
        ``twin_speed_gap_kmh`` uses the network mean speed of each step (the mean over the vehicles
        then in the network), not the vehicle-weighted ``mean_speed_kmh``.
        """
        hours = self.steps * self._dt / 3600.0
        mean = self._sum / self._n if self._n else None
        var = self._sum_sq / self._n - mean**2 if mean is not None else None
        km = totals["distance_m"] / 1000.0
        inflow, outflow = self.departed / hours, self.arrived / hours
        return {
            "crashes": self.crashes,
            "inflow_vph": inflow,
            "outflow_vph": outflow,
            "throughput_efficiency": outflow / inflow if inflow > 0 else None,
            "mean_speed_kmh": 3.6 * mean if mean is not None else None,
            "episode_return": self.ret,
            **recovery,
            "co2_g_per_km": totals["co2_mg"] / 1000.0 / km if km > 0 and totals["co2_mg"] is not None else None,
            "fuel_ml_per_km": (totals["fuel_mg"] / self._fuel_density / km
                               if km > 0 and totals["fuel_mg"] is not None else None),
            "speed_cv": math.sqrt(max(var, 0.0)) / mean if mean and var is not None else None,
            "twin_speed_gap_kmh": 3.6 * self._gap_sum / self._gap_steps if self._gap_steps else None,
            "departed": self.departed,
            "arrived": self.arrived,
            "detections": self.detections,
            "injected": injected,
            "recovery_steps": self.recovery_steps,
            "max_insertion_backlog": self.backlog,
            "duration_s": self.steps * self._dt,
        }
