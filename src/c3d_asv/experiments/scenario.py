"""Scenario files (TOML): the vessel, where it starts, where it must hold station, for how long,
in what environment, with which sensors, timed changes and faults.

Files are validated on load; every error is a :class:`~c3d_asv.errors.ScenarioError` whose
message is one line naming the field and the allowed values. Built-in scenarios live in
``c3d_asv/experiments/scenarios/*.toml``; :func:`load_scenario` accepts a built-in name or a path.

Example file::

    name = "motor"
    duration_s = 200.0
    [vessel]
    preset = "wamv16"            # or plant = "package.module:Class" with [vessel.plant_kwargs]
    [vessel.overrides]           # any VesselParams field, e.g. another hull
    mass = 300.0
    [vessel.thrust]              # another motor: thrust at command +1 and -1 (magnitude), N
    forward_n = 240.0
    reverse_n = 100.0
    [initial]
    x_m = 0.0
    y_m = 0.0
    heading_deg = 0.0
    [goal]
    x_m = 12.0
    y_m = 9.0
    heading_deg = 60.0
    [[changes]]
    kind = "motor_efficiency"    # | thruster_angle | added_load | engine_trim | hull_drag
    time_s = 2.0
    side = "starboard"
    factor = 0.8
    [supervisor]
    manual_retrain_s = [1.0]     # manual retrains (the paper's lake tests)
    [controller.outer]           # controller settings for this vessel: plain fields of the parts
    u_max = 0.4                  # outer, lqr, cascade, pid, oracle_lqr, supervisor,
    [controller.oracle_lqr]      # calibration, nominal of ControllerSettings (lists for
    q = [2.0, 0.0, 400.0]        # tuples), checked on load
"""

from __future__ import annotations

import importlib
import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel import (
    CHANGE_KINDS,
    PRESETS,
    Current,
    Environment,
    SensorConfig,
    SensorFault,
    Simulator,
    TimedChange,
    VesselParams,
    WaveDrift,
    Wind,
)
from c3d_asv.vessel.sensors import CHANNELS, FAULT_KINDS

__all__ = ["Scenario", "load_scenario", "builtin_names", "scenario_from_dict", "is_fleet_table", "MetricSettings"]

_Finite = Field(allow_inf_nan=False)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class _Thrust(_Strict):
    forward_n: float = Field(gt=0.0, le=1e6, allow_inf_nan=False)
    reverse_n: float = Field(ge=0.0, le=1e6, allow_inf_nan=False)


class _Vessel(_Strict):
    preset: Literal[tuple(PRESETS)] = "wamv16"  # type: ignore[valid-type]
    plant: str | None = None
    plant_kwargs: dict[str, Any] = {}
    nominal_plant_kwargs: dict[str, Any] | None = None
    overrides: dict[str, float] = {}
    thrust: _Thrust | None = None

    @field_validator("plant")
    @classmethod
    def _plant_path(cls, v: str | None) -> str | None:
        if v is not None and (v.count(":") != 1 or not all(v.split(":"))):
            raise ValueError("must be 'package.module:Class'")
        return v


class _Simulation(_Strict):
    physics_dt_s: float = Field(0.01, gt=0.0, le=0.1, allow_inf_nan=False)
    control_dt_s: float = Field(0.1, gt=0.0, le=2.0, allow_inf_nan=False)


class _Pose(_Strict):
    x_m: float = Field(0.0, ge=-1e5, le=1e5, allow_inf_nan=False)
    y_m: float = Field(0.0, ge=-1e5, le=1e5, allow_inf_nan=False)
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0, allow_inf_nan=False)


class _Wind(_Strict):
    speed_mps: float = Field(0.0, ge=0.0, le=60.0, allow_inf_nan=False)
    direction_deg: float = Field(0.0, ge=-360.0, le=360.0, allow_inf_nan=False)
    gust_std_mps: float = Field(0.0, ge=0.0, le=30.0, allow_inf_nan=False)
    gust_tau_s: float = Field(2.0, gt=0.0, le=1e4, allow_inf_nan=False)


class _Waves(_Strict):
    enabled: bool = False
    amplitude_m: float = Field(0.0, ge=0.0, le=5.0, allow_inf_nan=False)
    direction_deg: float = Field(0.0, ge=-360.0, le=360.0, allow_inf_nan=False)
    drift_coefficient: float = Field(0.2, ge=0.0, le=1.0, allow_inf_nan=False)


class _Current(_Strict):
    speed_mps: float = Field(0.0, ge=0.0, le=5.0, allow_inf_nan=False)
    direction_deg: float = Field(0.0, ge=-360.0, le=360.0, allow_inf_nan=False)
    variation_std_mps: float = Field(0.0, ge=0.0, le=5.0, allow_inf_nan=False)
    variation_tau_s: float = Field(60.0, gt=0.0, le=1e6, allow_inf_nan=False)


class _Environment(_Strict):
    wind: _Wind = _Wind()
    waves: _Waves = _Waves()
    current: _Current = _Current()


class _Sensors(_Strict):
    position_std_m: float = Field(0.180, ge=0.0, le=100.0, allow_inf_nan=False)
    heading_std_rad: float = Field(0.008, ge=0.0, le=math.pi, allow_inf_nan=False)
    velocity_std_mps: float = Field(0.013, ge=0.0, le=10.0, allow_inf_nan=False)
    yaw_rate_std_radps: float = Field(0.008, ge=0.0, le=10.0, allow_inf_nan=False)
    pose_rate_hz: float | None = Field(None, gt=0.0, le=1e4, allow_inf_nan=False)
    velocity_rate_hz: float | None = Field(None, gt=0.0, le=1e4, allow_inf_nan=False)


_Side = Literal["port", "starboard", "left", "right"]


class _Change(_Strict):
    kind: Literal[tuple(CHANGE_KINDS)]  # type: ignore[valid-type]
    time_s: float = Field(ge=0.0, le=1e6, allow_inf_nan=False)
    side: _Side | None = None
    factor: float | None = Field(None, ge=0.0, le=2.0, allow_inf_nan=False)
    angle_deg: float | None = Field(None, ge=-90.0, le=90.0, allow_inf_nan=False)
    trim_deg: float | None = Field(None, ge=0.0, le=90.0, allow_inf_nan=False)
    mass_kg: float | None = Field(None, ge=0.0, le=1e5, allow_inf_nan=False)
    x_m: float | None = Field(None, ge=-50.0, le=50.0, allow_inf_nan=False)
    y_m: float | None = Field(None, ge=-50.0, le=50.0, allow_inf_nan=False)
    # ranges checked by HullDrag: one message with the range, open at 0 ((0, 10])
    surge_factor: float | None = Field(None, allow_inf_nan=False)
    sway_factor: float | None = Field(None, allow_inf_nan=False)
    yaw_factor: float | None = Field(None, allow_inf_nan=False)


_CHANGE_FIELDS = {
    "motor_efficiency": (("side", "factor"), ()),
    "thruster_angle": (("side", "angle_deg"), ()),
    "engine_trim": (("side", "trim_deg"), ()),
    "added_load": (("mass_kg",), ("x_m", "y_m")),
    "hull_drag": ((), ("surge_factor", "sway_factor", "yaw_factor")),
}


class _Fault(_Strict):
    kind: Literal[FAULT_KINDS]  # type: ignore[valid-type]
    channel: Literal[CHANNELS] = "all"  # type: ignore[valid-type]
    start_s: float = Field(0.0, ge=0.0, le=1e7, allow_inf_nan=False)
    duration_s: float = Field(1.0, ge=0.0, le=1e7, allow_inf_nan=False)
    magnitude: float = Field(10.0, ge=-1e4, le=1e4, allow_inf_nan=False)


class _Metrics(_Strict):
    reach_radius_m: float = Field(2.0, gt=0.0, le=1e3, allow_inf_nan=False)
    window_s: float = Field(60.0, gt=0.0, le=1e5, allow_inf_nan=False)


class _Supervisor(_Strict):
    manual_retrain_s: list[float] = []

    @field_validator("manual_retrain_s")
    @classmethod
    def _times(cls, v: list[float]) -> list[float]:
        for t in v:
            if not math.isfinite(t) or t < 0:
                raise ValueError("times must be finite and >= 0")
        return v


class _ScenarioFile(_Strict):
    name: str = Field(min_length=1, max_length=200)
    description: str = ""
    duration_s: float = Field(gt=0.0, le=86400.0, allow_inf_nan=False)  # one day, as c3d run --duration
    seed: int = Field(0, ge=0, le=2**32 - 1)
    vessel: _Vessel = _Vessel()
    simulation: _Simulation = _Simulation()
    initial: _Pose = _Pose()
    goal: _Pose
    environment: _Environment = _Environment()
    sensors: _Sensors = _Sensors()
    changes: list[_Change] = []
    faults: list[_Fault] = []
    metrics: _Metrics = _Metrics()
    supervisor: _Supervisor = _Supervisor()
    controller: dict[str, dict[str, Any]] = {}

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        if not v.isprintable():  # a NUL, tab or newline: figure titles and logs cannot show it
            raise ValueError("must not hold control characters (tab, newline, NUL, ...)")
        return v


@dataclass(frozen=True)
class MetricSettings:
    """How runs are scored.

    Attributes
    ----------
    reach_radius_m : float
        Errors are recorded from the first time the vessel is within this distance, m.
    window_s : float
        ... over this many seconds.
    """

    reach_radius_m: float = 2.0
    window_s: float = 60.0

    def __post_init__(self) -> None:
        for name, high in (("reach_radius_m", 1e3), ("window_s", 1e5)):  # the bounds of [metrics]
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= high):
                raise ScenarioError(f"metrics.{name}: must be a finite number in (0, {high:g}], got {v!r}")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    Attributes
    ----------
    name, description : str
    duration_s : float
        Run length, s (at most 86400, one day).
    seed : int
        Default seed.
    initial_pose, goal : tuple[float, float, float]
        ``(x m, y m, psi rad)``.
    params : VesselParams or None
        The vessel (preset plus overrides), when the built-in simulator is the plant; None
        for a plant of the user's own (``plant_path``), whose parameters the project does not
        know (such a file may not give the simulator's tables: ``[vessel] preset``,
        ``overrides``, ``thrust``, ``[simulation]``, ``[environment]``, ``[sensors]``,
        ``[[changes]]``, ``[[faults]]``; the plant models them itself).
    plant_path : str or None
        ``"package.module:Class"`` of an external plant, with ``plant_kwargs``.
    nominal_plant_kwargs : dict or None
        For an external plant: what replaces ``plant_kwargs`` entries to build the *nominal*
        vessel, whose own random walk trains the nominal model and on which the detector is
        calibrated (e.g. ``{ damaged = false }`` for a plant that damages itself during a run);
        None: the plant as ``plant_kwargs`` build it is the nominal vessel.
    changes, faults : tuple
        Timed changes and sensor faults.
    manual_retrain_s : tuple[float, ...]
        Times at which the supervisor is told to retrain (the paper's lake tests).
    controller : tuple
        Controller settings of the file's ``[controller.<part>]`` tables, as
        ``((part, ((field, value), ...)), ...)``; :meth:`controller_settings` applies them.
    """

    name: str
    description: str
    duration_s: float
    seed: int
    initial_pose: tuple[float, float, float]
    goal: tuple[float, float, float]
    params: VesselParams | None
    physics_dt: float
    control_dt: float
    environment: Environment
    sensors: SensorConfig
    changes: tuple[TimedChange, ...] = ()
    faults: tuple[SensorFault, ...] = ()
    metrics: MetricSettings = field(default_factory=MetricSettings)
    manual_retrain_s: tuple[float, ...] = ()
    plant_path: str | None = None
    plant_kwargs: dict[str, Any] = field(default_factory=dict)
    nominal_plant_kwargs: dict[str, Any] | None = None
    source: str = "<dict>"
    controller: tuple = ()

    def controller_settings(self, base=None):
        """``base`` (default: :class:`~c3d_asv.control.factory.ControllerSettings`) with the
        file's ``[controller.<part>]`` values (e.g. ``[controller.outer] u_max = 0.4`` for a
        slower vessel, ``[controller.oracle_lqr] q = [2, 0, 40]``). A relative
        ``[controller.calibration] logs`` file is taken relative to the scenario file."""
        from c3d_asv.control.factory import ControllerSettings

        settings = ControllerSettings() if base is None else base
        if not self.controller:
            return settings
        settings = settings.with_overrides({part: dict(values) for part, values in self.controller})
        logs = settings.calibration.logs
        if logs and not Path(logs).is_absolute() and not self.source.startswith(("builtin:", "<")):
            # a file named in a scenario file lies next to it
            settings = replace(settings, calibration=replace(settings.calibration,
                                                             logs=str(Path(self.source).parent / logs)))
        return settings

    def make_plant(self, *, changes: bool = True, faults: bool = True, weather_seed: int | None = None):
        """Build the plant (the simulator, or the external class named by ``vessel.plant``).

        Parameters
        ----------
        changes, faults : bool
            Include the timed changes / sensor faults (off to get the nominal vessel).
        weather_seed : int, optional
            The simulator's ``weather_seed`` (vessels given the same one feel the same gusts);
            an external plant ignores it.
        """
        if self.plant_path is not None:
            kwargs = self.plant_kwargs
            if not changes and self.nominal_plant_kwargs is not None:
                kwargs = {**kwargs, **self.nominal_plant_kwargs}
            return _import_plant(self.plant_path, kwargs)
        return Simulator(
            weather_seed=weather_seed,
            params=self.params,
            physics_dt=self.physics_dt,
            control_dt=self.control_dt,
            environment=self.environment,
            sensors=self.sensors,
            changes=self.changes if changes else (),
            faults=self.faults if faults else (),
        )

    @property
    def change_times_s(self) -> list[float]:
        """Times of the timed changes, s (sorted, unique)."""
        return sorted({c.time_s for c in self.changes})


def _plant_class(path: str) -> type:
    module_name, _, cls_name = path.partition(":")
    try:
        return getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, AttributeError) as exc:
        raise ScenarioError(f"vessel.plant: cannot import {path!r} ({type(exc).__name__}: {exc})") from None


def _import_plant(path: str, kwargs: dict[str, Any]):
    cls = _plant_class(path)
    try:
        plant = cls(**kwargs)
    except TypeError as exc:
        raise ScenarioError(f"vessel.plant_kwargs: {path} rejected them ({exc})") from None
    except Exception as exc:  # the user's constructor: whatever it raises is about its arguments or itself
        raise ScenarioError(f"vessel.plant: {path}({', '.join(kwargs)}) raised {type(exc).__name__}: {exc}") from None
    for attr in ("reset", "step", "truth", "control_dt"):
        if not hasattr(plant, attr):
            raise ScenarioError(f"vessel.plant: {path} does not follow the Plant contract (no {attr!r})")
    return plant


def _format(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<root>"
    msg = first["msg"]
    ctx = first.get("ctx") or {}
    if first["type"] == "literal_error" and "expected" in ctx:
        msg = f"must be one of {ctx['expected']}"
    elif first["type"] == "extra_forbidden":
        msg = "unknown field"
    more = len(err.errors()) - 1
    tail = f" (and {more} more error{'s' if more > 1 else ''})" if more else ""
    return f"{source}: {loc}: {msg}{tail}"


def scenario_from_dict(data: dict[str, Any], *, source: str = "<dict>") -> Scenario:
    """Validate a parsed scenario and build a :class:`Scenario`."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: <root>: must be a table")
    try:
        f = _ScenarioFile.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format(exc, source)) from None
    try:
        params = PRESETS[f.vessel.preset]()
        if f.vessel.overrides:
            params = params.with_overrides(**f.vessel.overrides)
        if f.vessel.thrust is not None:
            params = replace(params, curve=params.curve.scaled(forward_n=f.vessel.thrust.forward_n,
                                                               reverse_n=f.vessel.thrust.reverse_n))
        changes = []
        for i, c in enumerate(f.changes):
            required, optional = _CHANGE_FIELDS[c.kind]
            values = c.model_dump(exclude_none=True)
            for key in required:
                if key not in values:
                    raise ScenarioError(f"changes.{i}.{key}: required for kind {c.kind!r}")
            allowed = {"kind", "time_s", *required, *optional}
            for key in values:
                if key not in allowed:
                    raise ScenarioError(
                        f"changes.{i}.{key}: not a field of kind {c.kind!r}; allowed: {', '.join(sorted(allowed))}"
                    )
            values.pop("kind")
            changes.append(CHANGE_KINDS[c.kind](**values))
        faults = tuple(SensorFault(**x.model_dump()) for x in f.faults)
        sim = f.simulation
        n = sim.control_dt_s / sim.physics_dt_s
        if abs(n - round(n)) > 1e-6:
            k = max(1, math.ceil(sim.control_dt_s / sim.physics_dt_s - 1e-9))
            raise ScenarioError(f"simulation.control_dt_s: must be a whole multiple of physics_dt_s "
                                f"({sim.control_dt_s:g} s and {sim.physics_dt_s:g} s; e.g. physics_dt_s = "
                                f"{sim.control_dt_s / k:.6g} for {k} physics steps a period)")
        env = Environment(
            wind=Wind(**f.environment.wind.model_dump()),
            waves=WaveDrift(**f.environment.waves.model_dump()),
            current=Current(**f.environment.current.model_dump()),
        )
        sensors = SensorConfig(**f.sensors.model_dump())
        if f.vessel.plant is not None:
            _plant_class(f.vessel.plant)
            _only_for_the_simulator(f)
        if f.controller:  # checked here, applied by Scenario.controller_settings
            from c3d_asv.control.factory import ControllerSettings

            ControllerSettings().with_overrides(f.controller)
        controller = tuple((part, tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in values.items()))
                           for part, values in f.controller.items())
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return Scenario(
        name=f.name,
        description=f.description,
        duration_s=f.duration_s,
        seed=f.seed,
        initial_pose=(f.initial.x_m, f.initial.y_m, math.radians(f.initial.heading_deg)),
        goal=(f.goal.x_m, f.goal.y_m, math.radians(f.goal.heading_deg)),
        params=params if f.vessel.plant is None else None,
        physics_dt=sim.physics_dt_s,
        control_dt=sim.control_dt_s,
        environment=env,
        sensors=sensors,
        changes=tuple(changes),
        faults=faults,
        metrics=MetricSettings(**f.metrics.model_dump()),
        manual_retrain_s=tuple(f.supervisor.manual_retrain_s),
        plant_path=f.vessel.plant,
        plant_kwargs=dict(f.vessel.plant_kwargs),
        nominal_plant_kwargs=None if f.vessel.nominal_plant_kwargs is None else dict(f.vessel.nominal_plant_kwargs),
        source=source,
        controller=controller,
    )


#: What a scenario file describes of the built-in simulator, which a plant of the user's own
#: (``[vessel] plant``) models itself: given with one, it would be ignored.
_SIMULATOR_ONLY = (
    ("vessel.preset", lambda f: "preset" in f.vessel.model_fields_set),
    ("vessel.overrides", lambda f: bool(f.vessel.overrides)),
    ("vessel.thrust", lambda f: f.vessel.thrust is not None),
    ("simulation", lambda f: "simulation" in f.model_fields_set),
    ("environment", lambda f: "environment" in f.model_fields_set),
    ("sensors", lambda f: "sensors" in f.model_fields_set),
    ("changes", lambda f: bool(f.changes)),
    ("faults", lambda f: bool(f.faults)),
)


def _only_for_the_simulator(f: _ScenarioFile) -> None:
    """Refuse, in one line, a table of the built-in simulator beside ``[vessel] plant``."""
    for where, given in _SIMULATOR_ONLY:
        if given(f):
            raise ScenarioError(
                f"{where}: a table of the built-in simulator, not allowed with vessel.plant (a plant of your own "
                f"makes its own vessel, weather, sensors, control period and damage: pass them in "
                f"vessel.plant_kwargs)")


def _builtin_dir():
    return resources.files("c3d_asv.experiments") / "scenarios"


def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    """The TOML text of a built-in scenario."""
    path = _builtin_dir() / f"{name}.toml"
    if not path.is_file():
        raise ScenarioError(f"scenario: unknown built-in {name!r}; known: {', '.join(builtin_names())}")
    return path.read_text(encoding="utf-8")


def is_fleet_table(data: Any) -> bool:
    """Whether a parsed TOML file is a fleet file's (``[[vessels]]`` or ``[fleet]``; a scenario
    file has neither key)."""
    return isinstance(data, dict) and ("vessels" in data or "fleet" in data)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path.

    Raises
    ------
    ScenarioError
        One line naming the file, the field and the allowed values.
    """
    text_path = Path(name_or_path)
    if text_path.suffix == ".toml" or text_path.exists():
        source = str(text_path)
        try:
            text = text_path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{source}: cannot read ({type(exc).__name__})") from None
    else:
        source = f"builtin:{name_or_path}"
        text = builtin_text(str(name_or_path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML ({str(exc).splitlines()[0]})") from None
    if is_fleet_table(data):
        raise ScenarioError(f"{source}: a fleet file ([[vessels]], [fleet]), not a scenario file: run it with "
                            f"c3d fleet, or pick one vessel with --vessel NAME where the command takes it")
    return scenario_from_dict(data, source=source)
