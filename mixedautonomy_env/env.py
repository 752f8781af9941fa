"""The PettingZoo parallel environment over SUMO.

Agents: ``cav_0 .. cav_{n-1}`` (fixed CAV slots) and ``tl_0 .. tl_{m-1}`` (traffic lights), all
alive for the whole episode (``possible_agents == agents`` after reset). An empty CAV slot observes
zeros (``present`` = 0) and its action is ignored.

Actions: a CAV gives an acceleration in m/s^2, shape (1,); values outside
[-max_decel, max_accel] are clipped to the bounds. With ``control.cav_action = "residual"`` (the
default) it is added on top of the CAV's own IDM car following, and the CAV may then drive faster
than IDM up to the lane's speed and a safety envelope behind its leader (see
:func:`~mixedautonomy_env.kernel.safe_speed`), except near junctions with foes and where SUMO's
own speed is lower, where SUMO's cap stays and a residual can only slow it down; 0.0 is no command
at all, so an all-zeros policy is exactly the nominal run. With ``"absolute"`` it is the CAV's whole
acceleration as in Flow, capped at SUMO's IDM safe speed (so it can brake but not exceed IDM).
A light (``control.light_action = "programme"``, the default) gives 0 (follow its programme),
1 (extend the current green, up to ``max_green``) or 2 (end it, after ``min_green``); with ``"switch"``
(Flow) 0 keeps and 1 switches through ``yellow_time`` of yellow. Agents left out of the action dict
keep their nominal behaviour (SUMO car-following, the light's programme). Wrong shapes or dtypes,
NaN/inf and unknown agents raise ``ValueError`` or ``TypeError`` (:mod:`mixedautonomy_env.actions`).

Every agent gets the shared team reward; episodes truncate at the scenario's horizon (or, with
``episode.end = "after_recovery"``, soon after recovery). Recovery windows are judged against the
episode's fault-free twin, run inside ``reset()`` and cached per seed.
"""

from __future__ import annotations

import dataclasses
import logging
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec

from mixedautonomy_env import families
from mixedautonomy_env import observations as obs_mod
from mixedautonomy_env.actions import ActionParser
from mixedautonomy_env.config import (
    ScenarioConfig,
    build_config,
    config_to_dict,
    expand_dotted,
    merge_tables,
)
from mixedautonomy_env.demand import Demand, build_demand, vehicle_types
from mixedautonomy_env.detectors import FaultDetectors, FaultEvent
from mixedautonomy_env.families import State, StateInputs, build_network
from mixedautonomy_env.faults import Injection, Injectors
from mixedautonomy_env.kernel import CarFollowing, NetworkInfo, Snapshot, StepRequest
from mixedautonomy_env.lights import LightController, LightLayout, PhaseCommands, programme_commands
from mixedautonomy_env.metrics import EpisodeMetrics, fuel_density
from mixedautonomy_env.networks import BuiltNetwork
from mixedautonomy_env.recovery import RecoveryTracker, Twin
from mixedautonomy_env.rewards import OutflowWindow, relative_gap, team_reward
from mixedautonomy_env.scenarios import checked_scenario, load_scenario
from mixedautonomy_env.simulation import Simulation, open_simulation, sumo_command
from mixedautonomy_env.slots import SlotTable

if TYPE_CHECKING:
    from mixedautonomy_env.render import Renderer

logger = logging.getLogger(__name__)


def state_size(cfg: ScenarioConfig) -> int:
    """Length of ``state()`` for a scenario, from its config alone (Flow's layouts)."""
    return families.get(cfg.family).state_size(cfg)


class MixedAutonomyEnv(ParallelEnv):
    """A mixed-autonomy traffic scenario as a PettingZoo ``ParallelEnv``.

    Create it with :func:`parallel_env` or ``pettingzoo.make("parallel", "mixedautonomy/<id>-v0")``.
    ``overrides`` change the scenario config (validated, e.g. ``horizon=100`` or
    ``demand={"inflow": 1500.0}``).
    """

    metadata = {"name": "mixedautonomy_v0", "render_modes": ["rgb_array"], "is_parallelizable": True,
                "render_fps": 10}

    def __init__(self, scenario: str | ScenarioConfig, render_mode: str | None = None, **overrides: Any):
        cfg = _resolve_config(scenario, overrides)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = cfg
        self.render_mode = render_mode
        self._network = build_network(cfg.network)
        self._demand = build_demand(cfg, self._network)
        spec = self._network.spec
        self._n_cav, self._n_tl = cfg.control.cav_slots, len(spec.lights)
        self.possible_agents = [f"cav_{i}" for i in range(self._n_cav)] + [f"tl_{i}" for i in range(self._n_tl)]
        self.agents: list[str] = []
        self._cav_obs = obs_mod.observation_kind("cav", cfg.observation.cav)
        self._tl_obs = obs_mod.observation_kind("light", cfg.observation.light)
        cav_obs, tl_obs = self._cav_obs.space(), self._tl_obs.space()
        cav_act = gymnasium.spaces.Box(-cfg.control.max_decel, cfg.control.max_accel, (1,), np.float32)
        self._programme = cfg.control.light_action == "programme"
        tl_act = gymnasium.spaces.Discrete(3 if self._programme else 2)
        self.observation_spaces = {a: cav_obs if a.startswith("cav") else tl_obs for a in self.possible_agents}
        self.action_spaces = {a: cav_act if a.startswith("cav") else tl_act for a in self.possible_agents}
        self.state_space = gymnasium.spaces.Box(0.0, 1.0, (state_size(cfg),), np.float32)
        self._sim = None
        self._info: NetworkInfo | None = None
        self._np_random: np.random.Generator | None = None
        self._slots = SlotTable(self._n_cav)
        self._rows = np.full(self._n_cav, -1, dtype=np.int64)  # each slot's row in the snapshot's CAV arrays
        self._rows.flags.writeable = False
        self._slot_cavs: tuple[str, ...] | None = None  # the CAV ids the slot rows were computed for
        self._outflow = OutflowWindow(cfg.reward.outflow_window, cfg.step_length)
        self._outflow_state = OutflowWindow(10.0, cfg.step_length)  # Flow's bottleneck state: last 10 s
        main = spec.routes.get(spec.entries.get("main", ""), ())
        lanes = {e["id"]: int(e["numLanes"]) for e in spec.edges}
        self._entry_lanes = lanes[main[0]] if main else 1
        self._snap: Snapshot | None = None
        # simulated time (s) when the episode starts (after one insertion step and the warm-up) and ends
        self._episode_start = cfg.sim_step + cfg.warmup_steps * cfg.step_length
        self._episode_end = self._episode_start + cfg.horizon * cfg.step_length
        self._actions = cfg.control.actions
        self._residual = cfg.control.cav_action == "residual"
        self._parser = ActionParser(self.possible_agents, self._n_cav, (-cfg.control.max_decel, cfg.control.max_accel),
                                    tl_act.n, self._residual)
        self._car_following = {name: CarFollowing(vt.accel, vt.decel, vt.emergency_decel, vt.tau, vt.min_gap, vt.delta)
                               for name, vt in vehicle_types(cfg).items()}  # IDM of residual CAV actions
        self._accel_noise = {name: vt.accel_noise for name, vt in vehicle_types(cfg).items() if vt.accel_noise > 0}
        self._injectors = Injectors(cfg, spec, self._demand.modes)
        self._recovery = RecoveryTracker(cfg.recovery, cfg.step_length)
        # the fault-free twin (see _fault_free_twin): computed only where windows or the reward use it
        self._use_twin = cfg.recovery.reference == "twin" or cfg.reward.twin_gap_weight > 0
        self._twin_config = dataclasses.replace(cfg, faults=())  # the twin's part of the cache key
        self._twins: dict[tuple[ScenarioConfig, int], Twin] = {}  # (config without faults, SUMO seed) -> twin
        self._metrics = EpisodeMetrics(cfg.step_length, fuel_density(cfg.human.emission_class),
                                       closed=cfg.network.closed)
        self._detectors: FaultDetectors | None = None
        self._lights_held = False  # lights held by the agents (light_action "switch"), else on their programme
        self._mean_speed = 0.0
        self.fault_log: list[FaultEvent] = []  # this episode's detections
        self.last_episode: dict[str, float] | None = None  # metrics of the last finished episode
        self._t = 0
        self._lights: LightController | None = None
        self._state_fn = None
        self._renderer = None

    # -- PettingZoo API ---------------------------------------------------------------------
    def observation_space(self, agent: str) -> gymnasium.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new episode; ``seed`` makes it reproducible (None continues the env's RNG).

        ``seed`` is a non-negative integer (Python or numpy; ``np.int64(3)`` is the same episode as ``3``);
        a bool is a TypeError, a negative value a ValueError. If the SUMO worker process of this env has
        died, reset starts a new one. If the cached network or route file was deleted since the env was
        built, reset rebuilds it transparently (same path; see :func:`~mixedautonomy_env.families.build_network`).
        """
        if options:
            warnings.warn(f"reset options are not used by this environment: {sorted(options)}", stacklevel=2)
        sumo_seed, fault_seed, noise_seed = self._episode_seeds(seed)
        self._ensure_simulation()
        cfg = self.config
        twin = self._fault_free_twin(sumo_seed, noise_seed) if self._use_twin else None
        self._info = self._sim.start(self.sumo_args(sumo_seed), self._demand.modes, self._approaches(),
                                     cfg.sim_step, (self._episode_start, self._episode_end),
                                     cfg.detectors.slow_speed, noise_seed, self._car_following, cfg.sumo.emissions,
                                     self._accel_noise, cfg.detectors.light_wait == "queue")
        if self._lights is None:
            self._setup_static(self._info)
        for part in (self._slots, self._outflow, self._outflow_state, self._detectors, self._recovery,
                     self._metrics):
            part.reset()
        self._slot_cavs = None
        self._recovery.reset(twin)
        self._metrics.reset(twin)
        self._injectors.reset(np.random.default_rng(fault_seed))
        self.fault_log = []
        self._lights_held = self._actions == "always" and not self._programme
        first = StepRequest(light_states=self._lights.initial_states() if self._lights_held else {}, substeps=1)
        snap = self._sim.step(first)
        self._check_inserted(snap.departed)
        self._lights.observe(snap.light_state, cfg.sim_step, reset=True)
        self._count_arrivals(snap)
        for _ in range(cfg.warmup_steps):
            snap = self._advance(StepRequest(substeps=cfg.sims_per_step))
        self._snap, self._t = snap, 0
        self._mean_speed = float(snap.speed.mean()) if len(snap.speed) else 0.0
        self.agents = list(self.possible_agents)
        rows = self._update_slots(snap)
        infos = self._infos(rows, {}, self._actions == "always", ())
        obs = self._observe(snap, rows)
        if cfg.episode.start != "reset":
            obs, infos = self._fast_forward()
        return obs, infos

    def _episode_seeds(self, seed: Any) -> tuple[int, int, int]:
        """(SUMO, fault, noise) seeds of the next episode, from ``seed`` or the env's generator."""
        if seed is not None:
            if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
                raise TypeError(f"reset(seed=...) must be a non-negative integer or None, got "
                                f"{type(seed).__name__} {seed!r}")
            if seed < 0:
                raise ValueError(f"reset(seed=...) must be a non-negative integer or None, got {seed}")
            seed = int(seed)
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        sumo_seed, fault_seed, noise_seed = (int(x) for x in self._np_random.integers(0, 2**31 - 1, 3))
        return sumo_seed, fault_seed, noise_seed

    def _ensure_simulation(self) -> None:
        """A live simulation and network/route files on disk: a dead worker is replaced, a deleted
        cache entry rebuilt."""
        if self._sim is not None and not self._sim.in_process and not self._sim.alive:
            logger.warning("%s: the SUMO worker process had exited; starting a new one", self.config.id)
            self._sim.close()
            self._sim = None
        if not (self._network.net_file.is_file() and self._demand.route_file.is_file()):
            self._network = build_network(self.config.network)  # same geometry, same cache path
            self._demand = build_demand(self.config, self._network)
        if self._sim is None:
            self._sim = open_simulation()

    def _fast_forward(self) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Run nominal steps until a window opens or, with ``episode.start = "before_fault"``,
        ``episode.lead_time`` s before the first scheduled fault (at the latest the last step); return
        that step's obs and infos."""
        cfg, dt = self.config, self.config.step_length
        first = self._injectors.next_start() if cfg.episode.start == "before_fault" else None
        hand_over = cfg.horizon - 1 if first is None else max(0, int((first - cfg.episode.lead_time) / dt))
        obs, infos = self._observe(self._snap, self._rows), {}
        while self._t < min(hand_over, cfg.horizon - 1) and not self._recovery.open:
            obs, _, _, _, infos = self.step({})
        if not infos:
            infos = self._infos(self._rows, {}, self._actions == "always", ())
        return obs, infos

    def step(self, actions: Mapping[str, Any]):
        """Apply one action per agent (missing agents keep nominal behaviour); advance one env step."""
        if not self.agents:
            raise RuntimeError("step() called with no episode running; call reset() first")
        accel, light = self._parser.parse(actions, self._slots.slots)
        under_control = self._actions == "always" or (self._actions == "on_faults" and self._recovery.open)
        snap = self._advance(self._request(accel, light, under_control))
        self._snap, self._t = snap, self._t + 1
        events = self._detect(snap)
        rows = self._update_slots(snap)
        reward, terms = self._score(snap, rows, events, under_control)
        return self._outputs(snap, rows, reward, terms, under_control, tuple(events))

    def _request(self, accel: dict[str, float], light: np.ndarray, under_control: bool) -> StepRequest:
        """This step's commands: the agents' actions (when under control, never on a faulted vehicle or
        light) and the fault injectors' calls."""
        cfg, dt = self.config, self.config.step_length
        faults = self._injectors.plan(self._t * dt, self._snap, self._sim)
        accel = {v: a for v, a in accel.items() if v not in faults.blocked} if under_control else {}
        if not self._n_tl:
            light_states, light_programs, timing = {}, {}, PhaseCommands({}, ())
        elif self._programme:
            light_states, light_programs = {}, {self._lights.layout.ids[i]: "0" for i in faults.released}
            timing = (programme_commands(light, self._lights, faults.frozen, cfg.control.min_green,
                                         cfg.control.max_green, dt)
                      if under_control else _NO_TIMING)  # not under control: every light follows its programme
        else:
            light_states, light_programs = self._light_commands(under_control, light == 1, faults.frozen,
                                                                faults.released)
            timing = PhaseCommands({}, ())
        residual, accel = (accel, {}) if self._residual else ({}, accel)
        return StepRequest(accel=accel, residual=residual, light_states=light_states, light_programs=light_programs,
                           light_extend=timing.extend, light_end=timing.end, commands=faults.calls,
                           noise_sigma=faults.noise_sigma, substeps=cfg.sims_per_step)

    def _detect(self, snap: Snapshot) -> list[FaultEvent]:
        """Run the detectors and the recovery windows on the new snapshot; return this step's events."""
        t = self._t * self.config.step_length
        events, active = self._detectors.step(t, snap, self._lights_held)
        self.fault_log.extend(events)
        if len(snap.speed):  # np.mean's own formula (pairwise sum / count), without its wrapper
            self._mean_speed = float(snap.speed.sum()) / len(snap.speed)
        self._recovery.step(t, self._mean_speed, events[0].kind if events else None, active)
        return events

    def _score(self, snap: Snapshot, rows: np.ndarray, events: list[FaultEvent], under_control: bool
               ) -> tuple[float, dict[str, float]]:
        """The team reward and its terms; feeds the episode metrics."""
        twin = self._recovery.twin
        twin_speed = float(twin.speed[min(self._t, len(twin.speed)) - 1]) if twin is not None else None
        crashes = sum(e.kind == "crash" for e in events)
        reward, terms = self._reward(snap, rows, crashes,
                                     relative_gap(self._mean_speed, twin_speed) if twin is not None else 0.0)
        self._metrics.add(snap, reward, crashes, len(events), under_control,
                          max(twin_speed - self._mean_speed, 0.0) if twin is not None else None)
        return reward, terms

    def _outputs(self, snap: Snapshot, rows: np.ndarray, reward: float, terms: dict[str, float],
                 under_control: bool, events: tuple[FaultEvent, ...]):
        """PettingZoo's five dicts; at the horizon the infos carry the episode summary."""
        truncated = self._t >= self.config.horizon or self._recovered_long_enough()
        obs = self._observe(snap, rows)
        rewards = dict.fromkeys(self.agents, reward)
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, truncated)
        infos = self._infos(rows, terms, under_control, events)
        if truncated:
            self.last_episode = self._episode_summary()
            for info in infos.values():
                info["episode"] = self.last_episode
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    @property
    def injection_log(self) -> list[Injection]:
        """This episode's injected faults (start and end records)."""
        return self._injectors.log

    @property
    def recovery_windows(self):
        """This episode's recovery windows."""
        return list(self._recovery.windows)

    @property
    def twin(self) -> Twin | None:
        """This episode's fault-free twin (None where neither ``recovery.reference = "twin"`` nor
        ``reward.twin_gap_weight`` uses it)."""
        return self._recovery.twin

    # -- read-only views (tests, benchmarks, diagnostics); none of them changes the episode ------
    @property
    def simulation(self) -> Simulation | None:
        """The simulation this env drives (None before the first reset and after close): an
        :class:`~mixedautonomy_env.simulation.InProcessSimulation` (``.kernel`` is the
        :class:`~mixedautonomy_env.kernel.Kernel`) or a
        :class:`~mixedautonomy_env.simulation.WorkerSimulation` (``.alive``, ``.pid``). Reading
        through it (``call``, ``vehicles``) is safe; commands through it bypass the env."""
        return self._sim

    @property
    def snapshot(self) -> Snapshot | None:
        """The :class:`~mixedautonomy_env.kernel.Snapshot` after the last step (or reset), None
        before the first reset. Its arrays belong to the env: read them, copy to keep them."""
        return self._snap

    @property
    def episode_step(self) -> int:
        """Env steps taken since the warm-up ended (those ``episode.start`` fast-forwards included):
        the episode time is ``episode_step * config.step_length`` s."""
        return self._t

    @property
    def mean_speed(self) -> float:
        """The network mean speed after the last step, m/s (the mean over the vehicles then in the
        network; the previous value while it is empty). Recovery windows and the twin gap use it."""
        return self._mean_speed

    @property
    def slots(self) -> tuple[str | None, ...]:
        """The SUMO vehicle id in each CAV slot (agent ``cav_i`` is slot i), None for an empty slot."""
        return tuple(self._slots.slots)

    @property
    def slot_rows(self) -> np.ndarray:
        """Each CAV slot's row in the snapshot's CAV arrays (``snapshot.cav_ids`` order), -1 for an
        empty slot; int64 [cav_slots], read-only."""
        return self._rows

    @property
    def light_layout(self) -> LightLayout | None:
        """Which signal links of each light serve which direction, in the agents' light order
        (``tl_i`` is ``light_layout.ids[i]``); None before the first reset."""
        return self._lights.layout if self._lights is not None else None

    @property
    def network(self) -> BuiltNetwork:
        """The built network: its netconvert ``spec`` (edges, lights, approaches, routes) and the
        cached ``net_file`` SUMO loads."""
        return self._network

    @property
    def demand(self) -> Demand:
        """The built demand: the ``route_file`` SUMO loads, the initial vehicles and the vehicle
        types' speed and lane-change modes."""
        return self._demand

    @property
    def network_info(self) -> NetworkInfo | None:
        """Static data SUMO reported for the loaded network (lanes, edges, light links); None before
        the first reset."""
        return self._info

    @property
    def state_function(self) -> State | None:
        """The family's centralized-state function behind :meth:`state` (``size`` and the family's
        layout constants); None before the first reset."""
        return self._state_fn

    @property
    def cached_twins(self) -> int:
        """How many fault-free twins this env holds (one per SUMO seed, at most :data:`TWIN_CACHE`)."""
        return len(self._twins)

    @property
    def renderer(self) -> Renderer | None:
        """The rgb_array renderer, created by the first :meth:`render` call (None before);
        ``renderer.base`` is the static picture of the lanes."""
        return self._renderer

    @property
    def episode_span(self) -> tuple[float, float]:
        """Simulated time (s) at which episodes start (one insertion step and the warm-up after
        SUMO's start) and end (after the horizon): the span of SUMO's emission and traffic totals."""
        return self._episode_start, self._episode_end

    def sumo_args(self, seed: int) -> list[str]:
        """The SUMO command line (without the binary and the edge-data request) of an episode with
        SUMO seed ``seed``: network, routes, step length, seed and the scenario's ``[sumo]`` options."""
        return sumo_command(self.config, self._network.net_file, self._demand.route_file, seed)

    def _recovered_long_enough(self) -> bool:
        """``episode.end = "after_recovery"``: ``margin`` s have passed since the last window closed."""
        ep = self.config.episode
        if ep.end != "after_recovery" or self._recovery.open or not self._recovery.windows:
            return False
        closed = self._recovery.windows[-1].closed
        return closed is not None and self._t * self.config.step_length >= closed + ep.margin - 1e-9

    def _light_commands(self, under_control: bool, switch: np.ndarray, frozen: set[int], released: set[int]
                        ) -> tuple[dict[str, str], dict[str, str]]:
        """light_action "switch": signal strings to set and lights to hand back to their programme."""
        if not self._n_tl:
            return {}, {}
        ids, shown = self._lights.layout.ids, self._snap.light_state
        states: dict[str, str] = {}
        programs: dict[str, str] = {}
        if under_control and not self._lights_held:  # take over: hold what each light shows now
            states.update((tl, shown[i]) for i, tl in enumerate(ids) if i not in frozen)
            self._lights_held = True
        elif not under_control and self._lights_held:  # hand back to the programmes
            programs.update((tl, "0") for i, tl in enumerate(ids) if i not in frozen)
            self._lights_held = False
        if not self._lights_held:
            programs.update((ids[i], "0") for i in released)
        if under_control:
            switch = switch & ~np.isin(np.arange(len(ids)), list(frozen))
            states.update((tl, s) for tl, s in self._lights.command(switch).items()
                          if ids.index(tl) not in frozen)
        return states, programs

    def arrival_curves(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The fault-free twin's and the episode's cumulative regular arrivals by env step, so far:
        ``(twin, episode)`` int arrays of one length (vehicles; surge vehicles left out), whose gap
        ``fault_delay_vh`` sums (``metrics.open_delay``). None on a closed network or without a twin."""
        return self._metrics.arrival_curves()

    def _episode_summary(self) -> dict[str, float]:
        return self._metrics.summary(self._sim.episode_totals(), self._recovery.summary(),
                                     sum(i.detail == "start" for i in self._injectors.log))

    def state(self) -> np.ndarray:
        """The family's centralized observation (Flow's layout), float32 in [0, 1]."""
        if self._snap is None:
            raise RuntimeError("state() needs a running episode; call reset() first")
        return self._state_fn(StateInputs(self._snap, self._rows, self._sim.vehicles, self._lights,
                                          self._outflow_state.vph()))

    def render(self) -> np.ndarray | None:
        """A top-down RGB image (H, W, 3) uint8 of the current state when render_mode='rgb_array': a
        header with the scenario, the clock, the recovery window and the active faults, the map (speed
        colours, CAV and human shapes, signals, fault markers) and a legend (docs/rendering.md)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._snap is None:
            raise RuntimeError("render() needs a running episode; call reset() first")
        from mixedautonomy_env.render import Renderer, overlay

        if self._renderer is None:
            self._renderer = Renderer(self._sim.lane_shapes(), self._info)
        return self._renderer.draw(self._sim.positions(), self._snap.light_state, overlay(self))

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None
        self.agents = []

    # -- internals --------------------------------------------------------------------------
    def _fault_free_twin(self, sumo_seed: int, noise_seed: int) -> Twin:
        """The fault-free twin of the episode about to start: the same route file and SUMO seed with
        no faults (hence no sensor noise) and nominal control - exactly the requests of a
        ``control.actions = "never"``, ``faults = []`` episode - run for the warm-up and the horizon
        on this env's own simulation (libsumo holds one per process), which reset then starts again
        for the real episode. SUMO restarts from its seed, so the real episode is the same with or
        without a twin before it. Cached per (config without faults, SUMO seed), at most
        :data:`TWIN_CACHE` entries: a repeated seed costs nothing, a new one a nominal episode of
        SUMO steps and snapshots (no actions, observations or rewards): measured +0.5-0.8 x a nominal
        reset + episode in-process, +40-46% of a random-action one; about twice that through a
        worker (one pipe round trip per step)."""
        key = (self._twin_config, sumo_seed)
        twin = self._twins.get(key)
        if twin is not None:
            return twin
        cfg = self.config
        self._sim.start(self.sumo_args(sumo_seed), self._demand.modes, self._approaches(), cfg.sim_step,
                        (self._episode_start, self._episode_end), cfg.detectors.slow_speed, noise_seed,
                        self._car_following, False, self._accel_noise)  # the twin needs no emission totals
        departed, speed, arrivals, count = self._sim.run_nominal(cfg.warmup_steps, cfg.horizon, cfg.sims_per_step)
        self._check_inserted(departed)
        speed.flags.writeable = arrivals.flags.writeable = count.flags.writeable = False
        twin = Twin(speed, arrivals, count)
        if len(self._twins) >= TWIN_CACHE:
            del self._twins[next(iter(self._twins))]  # the oldest
        self._twins[key] = twin
        return twin

    def _approaches(self) -> dict[str, tuple[str, str, str, str]]:
        """Each light's approach edges (W, S, E, N), in the agents' light order (tl_i = spec.lights[i])."""
        spec = self._network.spec
        return {tl: spec.approaches[tl] for tl in spec.lights}

    def _setup_static(self, info: NetworkInfo) -> None:
        spec = self._network.spec
        layout = LightLayout.from_links(spec.lights, info.light_links, spec.approaches)
        self._lights = LightController(layout, self.config.control.yellow_time)
        self._lane_feats = obs_mod.lane_features(info)
        cfg = self.config
        initial = tuple(v.id for v in self._demand.initial)
        self._state_fn = families.get(cfg.family).make_state(cfg, spec, info, initial)
        assert self._state_fn.size == self.state_space.shape[0], (self._state_fn.size, self.state_space)
        self._detectors = FaultDetectors(cfg.detectors, cfg.step_length, info)

    def _advance(self, req: StepRequest) -> Snapshot:
        snap = self._sim.step(req)
        if self._n_tl:
            self._lights.observe(snap.light_state, self.config.step_length)
        self._count_arrivals(snap)
        return snap

    def _count_arrivals(self, snap: Snapshot) -> None:
        """Feed the reward's outflow window and the bottleneck state's 10 s window."""
        self._outflow.add(len(snap.arrived))
        self._outflow_state.add(len(snap.arrived))

    def _check_inserted(self, departed: tuple[str, ...]) -> None:
        expected = [v.id for v in self._demand.initial]
        missing = sorted(set(expected) - set(departed))
        if missing:
            raise RuntimeError(
                f"{self.config.id}: {len(missing)} of {len(expected)} initial vehicles could not be "
                f"inserted ({', '.join(missing[:5])}...); the network is too crowded for demand.humans + "
                f"demand.cavs - lower them or lengthen the network"
            )


    def _update_slots(self, snap: Snapshot) -> np.ndarray:
        """Each CAV slot's row in the snapshot's CAV arrays (-1 empty); unchanged CAVs (the same ids
        in the same order as last step) keep the slots and rows, so they are not recomputed."""
        if snap.cav_ids != self._slot_cavs:
            self._rows = SlotTable.rows(self._slots.update(snap.cav_ids), snap.cav_ids)
            self._rows.flags.writeable = False  # kept across steps and shown as slot_rows
            self._slot_cavs = snap.cav_ids
        return self._rows

    def _observe(self, snap: Snapshot, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Every agent's observation, from the scenario's registered observation functions."""
        out: dict[str, np.ndarray] = {}
        inputs = obs_mod.ObservationInputs(snap, rows, self._lane_feats, self._lights, self.config)
        if self._n_cav:
            out.update(zip(self.possible_agents[: self._n_cav], self._cav_obs(inputs, self._n_cav)))
        if self._n_tl:
            out.update(zip(self.possible_agents[self._n_cav:], self._tl_obs(inputs, self._n_tl)))
        return out

    def _reward(self, snap: Snapshot, rows: np.ndarray, crashes: int = 0, twin_gap: float = 0.0
                ) -> tuple[float, dict[str, float]]:
        """The team reward (:func:`~mixedautonomy_env.rewards.team_reward`): ``crashes`` this step
        (crash detections), ``twin_gap`` the relative speed gap to the fault-free twin."""
        outflow = self._outflow.vph()
        used = rows[rows >= 0]
        speeds, gaps = snap.cav_speed[used], snap.cav_leader_gap[used]
        return team_reward(self.config.reward, snap.speed, bool(snap.collisions), outflow,
                           self._entry_lanes, speeds, gaps, crashes, twin_gap, snap)

    def _infos(self, rows: np.ndarray, terms: dict[str, float], under_control: bool,
               events: tuple[FaultEvent, ...]) -> dict[str, dict[str, Any]]:
        """Every agent's info dict; lights are always present. ``faults`` and ``reward_terms`` are the
        step's (shared by all agents, like the team reward)."""
        active = self._recovery.open
        present = (rows >= 0).tolist() + [True] * self._n_tl
        return {a: {"present": p, "fault_active": active, "under_control": under_control, "faults": events,
                    "reward_terms": terms} for a, p in zip(self.possible_agents, present)}


_NO_TIMING = PhaseCommands({}, ())  # no change to any light programme's timing
TWIN_CACHE = 256  # fault-free twins kept per env (one per SUMO seed; ~16 kB each at 1000 steps)


def _resolve_config(scenario: str | ScenarioConfig, overrides: Mapping[str, Any]) -> ScenarioConfig:
    if isinstance(scenario, ScenarioConfig):
        if not overrides:
            return scenario
        data = merge_tables(config_to_dict(scenario), expand_dotted(overrides))
        return checked_scenario(build_config(ScenarioConfig, data))
    return load_scenario(scenario, overrides)


def parallel_env(scenario: str | ScenarioConfig, render_mode: str | None = None, **overrides: Any) -> MixedAutonomyEnv:
    """A scenario as a PettingZoo parallel env, e.g. ``parallel_env("grid_1", horizon=100)``."""
    return MixedAutonomyEnv(scenario, render_mode=render_mode, **overrides)


def env(scenario: str | ScenarioConfig, render_mode: str | None = None, **overrides: Any):
    """A scenario as a PettingZoo AEC env (the parallel env through ``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(scenario, render_mode, **overrides))
