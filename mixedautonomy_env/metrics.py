"""Per-episode metrics (ARCHITECTURE.md section 5). Names and units are part of the API.

Accumulated every env step after the warm-up and returned in ``infos[agent]["episode"]`` at the
episode's last step. CO2 and fuel are SUMO's own emission model totals (HBEFA4 by default) over the
episode, divided by the vehicle-kilometres SUMO counted on the same edges.

**Recovery in physical units** (suite v5), against the episode's fault-free twin
(:class:`~mixedautonomy_env.recovery.Twin`: the same seed and demand, no faults, nominal control),
over the steps the episode ran:

* Open networks (bottleneck, merge, grid): ``fault_delay_vh`` = dt/3600 x sum over steps k of
  max(A_twin(k) - A(k), 0), with A(k) the vehicles of the regular demand that have arrived by step k
  (cumulative; dt the env step, s). Both runs load the same vehicles at the same times, so
  A_twin(k) - A(k) is the number of extra vehicles in the system at step k - in the network or held
  back at insertion - and the sum is the area between the cumulative arrival curves: the vehicle-hours
  lost (Newell's queueing delay). A vehicle removed after a crash never arrives: it counts as held
  back to the end of the episode. Vehicles a ``demand_surge`` adds are extra demand, not in the twin:
  they are left out of A (their delay on the regular traffic is counted, their own trips are not).
* The closed figure eight (nobody arrives): the distance deficit at the twin's speed,
  ``fault_delay_vh`` = max(X_twin - X, 0) / X_twin x H_twin, with X the vehicle-metres driven (sum over
  steps of the vehicles' speeds x dt) and H_twin the twin's vehicle-hours in the network: the time the
  twin's traffic would need to drive the missing distance.
* Only the shortfall below the twin counts. Time gained over it (the same sums with the sign turned)
  is ``nominal_gain_vh`` and never counts as recovery.
* ``twin_mean_speed_kmh`` (vehicle-weighted, as ``mean_speed_kmh``), ``twin_outflow_vph`` (None on the
  closed network) and ``twin_vehicle_hours`` (H_twin) are the twin's own values over the same steps.
  Without a twin (``recovery.reference = "pre_fault"`` and no twin-gap reward) all five are None.
"""

from __future__ import annotations

import math

import numpy as np

from mixedautonomy_env.kernel import Snapshot
from mixedautonomy_env.recovery import Twin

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
    "fault_delay_vh": "vehicle-hours lost against the fault-free twin (shortfall only)",
    "nominal_gain_vh": "vehicle-hours gained over the fault-free twin (never recovery)",
    "twin_mean_speed_kmh": "km/h, the fault-free twin's mean_speed_kmh",
    "twin_outflow_vph": "veh/h, the fault-free twin's outflow_vph",
    "twin_vehicle_hours": "vehicle-hours the fault-free twin's traffic spent in the network",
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


def open_delay(twin_arrivals: np.ndarray, arrivals: np.ndarray, dt: float) -> tuple[float, float]:
    """(fault_delay_vh, nominal_gain_vh) of an open network from the regular demand's arrivals per env
    step of the episode and of its twin over the same steps (``dt`` s per step): dt/3600 x the summed
    positive and negative parts of A_twin(k) - A(k), the cumulative arrival curves' gap."""
    if len(twin_arrivals) != len(arrivals):
        raise ValueError(f"the twin has {len(twin_arrivals)} steps of arrivals, the episode {len(arrivals)}")
    gap = np.cumsum(twin_arrivals, dtype=np.int64) - np.cumsum(arrivals, dtype=np.int64)
    return float(np.maximum(gap, 0).sum() * dt / 3600.0), float(np.maximum(-gap, 0).sum() * dt / 3600.0)


def closed_delay(twin_speed: np.ndarray, twin_count: np.ndarray, distance_m: float, dt: float
                 ) -> tuple[float, float]:
    """(fault_delay_vh, nominal_gain_vh) of a closed network: the relative deficit (surplus) of the
    vehicle-metres ``distance_m`` against the twin's (sum of speed m/s x count x ``dt`` s over the same
    steps) times the twin's vehicle-hours. An episode that equals its twin gives exactly 0 when
    ``distance_m`` is summed as :func:`vehicle_metres` sums it."""
    twin_m = vehicle_metres(twin_speed * twin_count, dt)
    hours = float(twin_count.sum()) * dt / 3600.0
    if twin_m <= 0:
        return 0.0, 0.0
    deficit = (twin_m - distance_m) / twin_m
    return max(0.0, deficit) * hours, max(0.0, -deficit) * hours


def vehicle_metres(per_step: np.ndarray | list[float], dt: float) -> float:
    """Vehicle-metres from the per-step sums of speeds (m/s; network mean x vehicles), ``dt`` s a step."""
    return float(np.sum(np.asarray(per_step, float))) * dt


def twin_summary(twin: Twin | None, steps: int, dt: float, closed: bool, arrivals: list[int], distance_m: float
                 ) -> dict[str, float | None]:
    """The five twin metrics of an episode of ``steps`` env steps (see the module docstring);
    ``arrivals`` are the episode's regular arrivals per step, ``distance_m`` its vehicle-metres
    (:func:`vehicle_metres`)."""
    keys = ("fault_delay_vh", "nominal_gain_vh", "twin_mean_speed_kmh", "twin_outflow_vph", "twin_vehicle_hours")
    if twin is None or twin.count is None or steps == 0:
        return dict.fromkeys(keys)
    speed, count, arr = twin.speed[:steps], twin.count[:steps], twin.arrivals[:steps]
    if closed:
        delay, gain = closed_delay(speed, count, distance_m, dt)
    else:
        delay, gain = open_delay(arr, np.asarray(arrivals, np.int64), dt)
    n = int(count.sum())
    return {"fault_delay_vh": delay, "nominal_gain_vh": gain,
            "twin_mean_speed_kmh": 3.6 * float(np.dot(speed, count)) / n if n else None,
            "twin_outflow_vph": None if closed else 3600.0 * float(arr.sum()) / (steps * dt),
            "twin_vehicle_hours": n * dt / 3600.0}


SURGE_TAG = "_surge."  # in the ids of the vehicles a demand_surge adds (faults.Injectors)


def fuel_density(emission_class: str) -> float:
    """Fuel density in g/l for a SUMO emission class (petrol unless the class names diesel)."""
    return FUEL_DENSITY["diesel" if "diesel" in emission_class.lower() else "petrol"]


class EpisodeMetrics:
    """Running sums of one episode."""

    def __init__(self, step_length: float, fuel_g_per_l: float, closed: bool = False) -> None:
        self._dt = step_length
        self._fuel_density = fuel_g_per_l
        self._closed = closed
        self.reset()

    def reset(self, twin: Twin | None = None) -> None:
        """Start an episode; ``twin`` is its fault-free twin (None: the twin metrics are None)."""
        self._twin = twin
        self._regular: list[int] = []  # arrivals of the regular demand (no surge vehicles), per step
        self._speed_sums: list[float] = []  # network mean speed x vehicles, per step (as the twin's)
        self.steps = 0
        self.ret = 0.0
        self.departed = self.arrived = self.crashes = self.detections = self.recovery_steps = 0
        self.backlog = 0
        self._n = 0
        self._sum = self._sum_sq = 0.0
        self._gap_sum, self._gap_steps = 0.0, 0

    def arrival_curves(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(twin, episode): the cumulative arrivals of the regular demand (surge vehicles left out) by
        each env step so far - the curves whose gap :func:`open_delay` sums. None on a closed network
        or without a twin."""
        if self._closed or self._twin is None or self._twin.count is None:
            return None
        mine = np.cumsum(np.asarray(self._regular, np.int64))
        return np.cumsum(self._twin.arrivals[:len(mine)], dtype=np.int64), mine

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
        self._regular.append(sum(SURGE_TAG not in v for v in snap.arrived) if snap.arrived else 0)
        self.crashes += crashes
        self.detections += detections
        self.recovery_steps += bool(under_control)
        self.backlog = max(self.backlog, snap.pending)
        v = snap.speed
        self._n += len(v)
        total = float(v.sum())
        self._sum += total
        self._speed_sums.append(total / len(v) * len(v) if len(v) else 0.0)  # the twin's mean x count, exactly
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
            **twin_summary(self._twin, self.steps, self._dt, self._closed, self._regular,
                           vehicle_metres(self._speed_sums, self._dt)),
            "departed": self.departed,
            "arrived": self.arrived,
            "detections": self.detections,
            "injected": injected,
            "recovery_steps": self.recovery_steps,
            "max_insertion_backlog": self.backlog,
            "duration_s": self.steps * self._dt,
        }
