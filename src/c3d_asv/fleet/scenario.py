"""Fleet files: several vessels in one stretch of water.

A fleet file is a scenario file whose vessels are listed in ``[[vessels]]`` tables. The water
and the run are shared: ``duration_s``, ``seed``, ``[simulation]``, ``[environment]`` and
``[metrics]`` sit at the top level. Each vessel table holds what a scenario file says of one
vessel: ``name`` (letters, digits and underscores, starting with a letter: it names the
vessel's output folder and its ROS namespace), ``[vessel]`` (preset, overrides, thrust, or an
external plant), ``initial``, ``goal``, ``changes``, ``faults``, ``sensors``, ``supervisor``
and ``controller`` settings.
``[fleet]`` sets the give-way rule (:class:`~c3d_asv.fleet.separation.SeparationParams`) and
``shared_weather`` (true by default: the vessels feel the same gusts at the same time)::

    name = "harbour"
    duration_s = 200.0

    [environment.wind]
    speed_mps = 3.0
    direction_deg = 270.0

    [fleet]
    safety_radius_m = 6.0

    [[vessels]]
    name = "alpha"
    initial = { x_m = 0.0, y_m = 0.0, heading_deg = 0.0 }
    goal = { x_m = 30.0, y_m = 0.0, heading_deg = 0.0 }

    [[vessels]]
    name = "bravo"
    initial = { x_m = 15.0, y_m = -15.0, heading_deg = 90.0 }
    goal = { x_m = 15.0, y_m = 15.0, heading_deg = 90.0 }
    [[vessels.changes]]
    kind = "motor_efficiency"
    time_s = 5.0
    side = "port"
    factor = 0.6
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from c3d_asv.errors import ScenarioError
from c3d_asv.experiments.scenario import Scenario, is_fleet_table, scenario_from_dict
from c3d_asv.fleet.separation import SeparationParams, SeparationRule

__all__ = ["FleetScenario", "VESSEL_NAME", "fleet_from_dict", "is_fleet_file", "load_fleet"]

#: Top-level keys of a fleet file; all but ``fleet`` and ``vessels`` are shared by every vessel.
_SHARED = ("duration_s", "seed", "simulation", "environment", "metrics")
_TOP = ("name", "description", *_SHARED, "fleet", "vessels")
#: Keys of one ``[[vessels]]`` table.
_MEMBER = ("name", "vessel", "initial", "goal", "changes", "faults", "sensors", "supervisor", "controller")
#: A vessel's name: it names the vessel's folder under ``c3d fleet --out`` and its ROS namespace
#: (``/NAME/c3d/goal``), so letters, digits and underscores, starting with a letter (which also
#: keeps ``..``, ``fleet.json`` and control characters out of the output folder).
VESSEL_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")


@dataclass(frozen=True)
class FleetScenario:
    """A validated fleet file.

    Attributes
    ----------
    name, description : str
    duration_s : float
        Run length, s.
    seed : int
        Default seed; vessel ``i`` draws its noise and gusts with ``seed + i``.
    vessels : tuple[Scenario, ...]
        One scenario per vessel, in the file's order (which is also the order of right of
        way among vessels under way), named ``"<fleet>/<vessel>"``.
    separation : SeparationParams
    shared_weather : bool
        ``[fleet] shared_weather`` (default true): every vessel feels the same gusts and
        current wander at the same time (the simulator's ``weather_seed``, from the run's seed);
        false: each vessel's weather is drawn with its own noise.
    source : str
    """

    name: str
    description: str
    duration_s: float
    seed: int
    vessels: tuple[Scenario, ...]
    separation: SeparationParams
    shared_weather: bool = True
    source: str = "<dict>"

    def make_plants(self, *, seed: int | None = None) -> list:
        """Every vessel's plant; with ``shared_weather``, all with the weather seed ``seed``
        (default: the file's seed)."""
        weather = (self.seed if seed is None else int(seed)) if self.shared_weather else None
        return [v.make_plant(weather_seed=weather) for v in self.vessels]

    @property
    def vessel_names(self) -> list[str]:
        """The vessels' own names (without the fleet's)."""
        return [v.name.split("/", 1)[1] for v in self.vessels]

    def rule(self, *, enabled: bool | None = None) -> SeparationRule:
        """The give-way rule for these goals (``enabled`` overrides the file's setting)."""
        params = self.separation
        if enabled is not None and enabled != params.enabled:
            params = replace(params, enabled=enabled)
        return SeparationRule(goals=[v.goal for v in self.vessels], params=params)


def fleet_from_dict(data: dict[str, Any], *, source: str = "<dict>") -> FleetScenario:
    """Validate a parsed fleet file and build a :class:`FleetScenario`.

    Raises
    ------
    ScenarioError
        One line naming the file, the field and what is allowed.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: <root>: must be a table")
    for key in data:
        if key not in _TOP:
            raise ScenarioError(f"{source}: {key}: unknown field; a fleet file has {', '.join(_TOP)}")
    name = data.get("name")
    if not isinstance(name, str) or not name or "/" in name or len(name) > 200 or not name.isprintable():
        raise ScenarioError(f"{source}: name: must be a non-empty string of at most 200 characters without '/' "
                            f"or control characters")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{source}: description: must be a string")
    members = data.get("vessels")
    if not isinstance(members, list) or not members or not all(isinstance(m, dict) for m in members):
        raise ScenarioError(f"{source}: vessels: must be one or more [[vessels]] tables")
    table = data.get("fleet", {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: fleet: must be a table")
    allowed = {f.name for f in fields(SeparationParams)} | {"shared_weather"}
    for key in table:
        if key not in allowed:
            raise ScenarioError(f"{source}: fleet.{key}: unknown field; allowed: {', '.join(sorted(allowed))}")
    table = dict(table)
    shared_weather = table.pop("shared_weather", True)
    if not isinstance(shared_weather, bool):
        raise ScenarioError(f"{source}: fleet.shared_weather: must be true or false")
    try:
        separation = SeparationParams(**table)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    shared = {k: data[k] for k in _SHARED if k in data}
    scenarios = []
    seen: set[str] = set()
    for i, member in enumerate(members):
        for key in member:
            if key not in _MEMBER:
                hint = " (shared by the fleet: set it at the top level)" if key in _SHARED else ""
                raise ScenarioError(f"{source}: vessels.{i}.{key}: unknown field{hint}; "
                                    f"a vessel has {', '.join(_MEMBER)}")
        vname = member.get("name")
        if not isinstance(vname, str) or VESSEL_NAME.fullmatch(vname) is None:
            raise ScenarioError(f"{source}: vessels.{i}.name: must be 1 to 64 letters, digits and underscores, "
                                f"starting with a letter (it names the vessel's output folder and ROS namespace), "
                                f"got {vname!r}")
        if vname in seen:
            raise ScenarioError(f"{source}: vessels.{i}.name: {vname!r} is used twice; names must differ")
        seen.add(vname)
        merged = {**shared, **member, "name": f"{name}/{vname}", "description": description}
        scenarios.append(scenario_from_dict(merged, source=f"{source}: vessels.{i}"))
    duration = scenarios[0].duration_s
    fleet = FleetScenario(name=name, description=description, duration_s=duration, seed=scenarios[0].seed,
                          vessels=tuple(scenarios), separation=separation, shared_weather=shared_weather,
                          source=source)
    try:
        fleet.rule()  # the goals' separation
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return fleet


def load_fleet(path: str | Path) -> FleetScenario:
    """Load a fleet file (TOML) by path.

    Raises
    ------
    ScenarioError
        One line naming the file, the field and the allowed values.
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: cannot read ({type(exc).__name__})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML ({str(exc).splitlines()[0]})") from None
    return fleet_from_dict(data, source=source)


def is_fleet_file(path: str | Path) -> bool:
    """Whether ``path`` is a TOML file with ``[[vessels]]`` tables or a ``[fleet]`` table (a
    fleet file, perhaps one that lacks its vessels: :func:`load_fleet` then says so); False for
    a name, an unreadable file or bad TOML (loading it as a scenario then says what is wrong).
    A scenario file has neither key."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return is_fleet_table(data)
