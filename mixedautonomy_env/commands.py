"""The typed requests to the kernel: the :data:`Command` s that faults send (one frozen dataclass per
libsumo action, applied by :class:`~mixedautonomy_env.kernel.Kernel`) and the :class:`StepRequest` of
one env step.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SetSpeed:
    """Hold a vehicle at ``speed`` m/s (SUMO's setSpeed); a negative speed hands it back to its
    car-following model."""

    vehicle: str
    speed: float


@dataclass(frozen=True)
class BrakeTo:
    """Brake a vehicle linearly to ``speed`` m/s over ``duration`` s (SUMO's slowDown)."""

    vehicle: str
    speed: float
    duration: float


@dataclass(frozen=True)
class SetSpeedMode:
    """Set a vehicle's SUMO speed mode (bit field: safe speed 1, max accel 2, max decel 4, ...)."""

    vehicle: str
    mode: int


@dataclass(frozen=True)
class HoldSignal:
    """Show ``state`` on a light until its programme is set again (SUMO's setRedYellowGreenState)."""

    light: str
    state: str


@dataclass(frozen=True)
class AddVehicle:
    """Insert a vehicle now on ``route`` (SUMO's vehicle.add with departLane ``lane``, speed m/s)."""

    vehicle: str
    route: str
    vtype: str
    lane: str
    speed: float


@dataclass(frozen=True)
class StopVehicle:
    """Stop a vehicle as SUMO models a breakdown: a stop on its lane, ``distance`` m ahead (where it
    comes to rest braking at the fault's deceleration; see
    :meth:`~mixedautonomy_env.kernel.Kernel.stop_distance`), lasting at most ``duration`` s once reached.
    A stopped vehicle is an obstacle SUMO's lane changers avoid, and it is never teleported."""

    vehicle: str
    distance: float
    duration: float


@dataclass(frozen=True)
class ResumeVehicle:
    """End a :class:`StopVehicle`: resume the vehicle if it stands at the stop, else drop the stop."""

    vehicle: str


@dataclass(frozen=True)
class CloseLane:
    """Close a lane to traffic (SUMO lane permissions: no passenger vehicles, the class of every
    vehicle here): lane changers leave it, no vehicle enters it, a vehicle on it at its end waits."""

    lane: str


@dataclass(frozen=True)
class OpenLane:
    """Open a lane closed by :class:`CloseLane` again (every vehicle class allowed, the networks' own
    permissions)."""

    lane: str


Command = (SetSpeed | BrakeTo | SetSpeedMode | HoldSignal | AddVehicle | StopVehicle | ResumeVehicle | CloseLane
           | OpenLane)


@dataclass
class StepRequest:
    """What to do in one env step: commands first, then ``substeps`` SUMO steps.

    ``accel`` (m/s^2) is applied at every substep to each named vehicle as Flow does:
    v_next = max(v + a*dt, 0) through ``slowDown`` for one step. ``light_states`` are set once at
    the start; ``light_programs`` hand a light back to its own programme; ``light_extend`` makes the
    current phase of a light last at least that many s more, ``light_end`` ends it now (SUMO's
    ``setPhaseDuration``: the programme's next phase follows). ``commands`` are the fault injectors'
    :data:`Command` s, applied once before the substeps, e.g. ``SetSpeed("human_main.3", 0.0)``. With
    ``noise_sigma`` > 0 every vehicle's speed after each substep moves by N(0, sigma) * dt, i.e. its
    applied acceleration gets Gaussian noise (from the kernel's generator, seeded at start).

    ``residual`` (m/s^2) is added at every substep on top of the vehicle's own IDM car following,
    within a safety envelope behind its leader (see :func:`~mixedautonomy_env.car_following.idm_speed`,
    :func:`~mixedautonomy_env.car_following.safe_speed` and ``Kernel._residual_speed``); a vehicle left
    out gets no command and SUMO drives it. While a vehicle has a residual its speed mode has the
    safe-speed bit cleared (except near junctions with foes and where SUMO's own speed is lower), and it
    gets its configured mode back at the first step without one. Name a vehicle in ``accel`` or
    ``residual``, not both.
    """

    accel: dict[str, float] = field(default_factory=dict)
    residual: dict[str, float] = field(default_factory=dict)
    light_states: dict[str, str] = field(default_factory=dict)
    light_programs: dict[str, str] = field(default_factory=dict)
    light_extend: dict[str, float] = field(default_factory=dict)
    light_end: tuple[str, ...] = ()
    commands: list[Command] = field(default_factory=list)
    noise_sigma: float = 0.0  # m/s^2, Gaussian noise on every vehicle's applied acceleration
    substeps: int = 1
    lean: bool = False  # return a snapshot with only time, vehicle ids/speeds and the event lists
