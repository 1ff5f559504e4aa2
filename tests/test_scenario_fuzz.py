"""Property-based: malformed scenario files always give exit code 2 and one line naming the field."""

from __future__ import annotations

import copy
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from c3d_asv.cli import main

BASE = {
    "name": "fuzz",
    "duration_s": 30.0,
    "vessel": {"preset": "wamv16"},
    "simulation": {"physics_dt_s": 0.01, "control_dt_s": 0.1},
    "initial": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0.0},
    "goal": {"x_m": 5.0, "y_m": 3.0, "heading_deg": 20.0},
    "environment": {
        "wind": {"speed_mps": 2.0, "direction_deg": 45.0, "gust_std_mps": 0.5, "gust_tau_s": 2.0},
        "waves": {"enabled": True, "amplitude_m": 0.05, "direction_deg": 10.0},
        "current": {"speed_mps": 0.1, "direction_deg": 0.0},
    },
    "sensors": {"position_std_m": 0.18, "heading_std_rad": 0.008},
    "changes": [
        {"kind": "motor_efficiency", "time_s": 2.0, "side": "starboard", "factor": 0.8},
        {"kind": "added_load", "time_s": 3.0, "mass_kg": 50.0, "x_m": 0.0, "y_m": -1.0},
        {"kind": "hull_drag", "time_s": 4.0, "surge_factor": 2.0, "yaw_factor": 1.5},
    ],
    "faults": [{"kind": "dropout", "channel": "pose", "start_s": 5.0, "duration_s": 2.0}],
    "metrics": {"reach_radius_m": 2.0, "window_s": 60.0},
}

# (path, field name the message must contain)
NUMERIC = [
    (("duration_s",), "duration_s"),
    (("simulation", "physics_dt_s"), "physics_dt_s"),
    (("simulation", "control_dt_s"), "control_dt_s"),
    (("initial", "x_m"), "x_m"),
    (("goal", "heading_deg"), "heading_deg"),
    (("environment", "wind", "speed_mps"), "speed_mps"),
    (("environment", "wind", "gust_tau_s"), "gust_tau_s"),
    (("environment", "waves", "amplitude_m"), "amplitude_m"),
    (("environment", "current", "speed_mps"), "speed_mps"),
    (("sensors", "position_std_m"), "position_std_m"),
    (("sensors", "heading_std_rad"), "heading_std_rad"),
    (("changes", 0, "time_s"), "time_s"),
    (("changes", 0, "factor"), "factor"),
    (("changes", 1, "mass_kg"), "mass_kg"),
    (("changes", 2, "surge_factor"), "surge_factor"),
    (("changes", 2, "yaw_factor"), "yaw_factor"),
    (("faults", 0, "duration_s"), "duration_s"),
    (("metrics", "window_s"), "window_s"),
]
# values invalid for every numeric field above (all have bounds; none accepts these)
BAD_NUMBERS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, True, False, [1.0], {"a": 1}]),
    st.floats(min_value=1e8, max_value=1e300),
    st.floats(min_value=-1e300, max_value=-1e8),
    st.integers(min_value=10**9, max_value=10**15),
    st.text(alphabet="abcxyz -_0123456789.", max_size=12),
)
BAD_CHOICES = [
    (("vessel", "preset"), "preset", st.sampled_from(["wamv18", "", "WAMV16", 3])),
    (("vessel", "plant"), "plant", st.sampled_from(["no_module_here:Boat", "nocolon", "os:NoSuchClass", ":x"])),
    (("changes", 0, "kind"), "kind", st.sampled_from(["explode", "rudder", "", 7])),
    (("changes", 0, "side"), "side", st.sampled_from(["up", "middle", "", 1])),
    (("faults", 0, "kind"), "kind", st.sampled_from(["meltdown", "drop", None and "x" or "DROPOUT"])),
    (("faults", 0, "channel"), "channel", st.sampled_from(["gps", "imu", ""])),
    (("environment", "waves", "enabled"), "enabled", st.sampled_from(["yes please", 2.5, [True]])),
]
MISSING = [(("name",), "name"), (("goal",), "goal"), (("duration_s",), "duration_s"),
           (("changes", 0, "factor"), "factor"), (("changes", 1, "mass_kg"), "mass_kg")]


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(d, prefix=""):
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines) + "\n"
    for k, v in tables:
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out += f"\n[{name}]\n" + to_toml(v, prefix=name + ".")
        else:
            for item in v:
                out += f"\n[[{name}]]\n" + to_toml(item, prefix=name + ".")
    return out


def _set(d, path, value):
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value


def _del(d, path):
    for p in path[:-1]:
        d = d[p]
    del d[path[-1]]


@st.composite
def malformed(draw):
    doc = copy.deepcopy(BASE)
    kind = draw(st.sampled_from(["number", "choice", "missing", "unknown"]))
    if kind == "number":
        path, field = draw(st.sampled_from(NUMERIC))
        _set(doc, path, draw(BAD_NUMBERS))
    elif kind == "choice":
        path, field, values = draw(st.sampled_from(BAD_CHOICES))
        _set(doc, path, draw(values))
    elif kind == "missing":
        path, field = draw(st.sampled_from(MISSING))
        _del(doc, path)
    else:
        table = draw(st.sampled_from([(), ("vessel",), ("environment", "wind"), ("sensors",), ("changes", 0)]))
        field = draw(st.from_regex(r"zz[a-z_]{1,10}", fullmatch=True))
        target = doc
        for p in table:
            target = target[p]
        target[field] = 1.0
    return to_toml(doc), field


def test_base_document_is_valid(tmp_path):
    f = tmp_path / "base.toml"
    f.write_text(to_toml(BASE))
    assert main(["scenarios", "validate", str(f)]) == 0


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=malformed())
def test_malformed_files_exit_2_with_one_line_naming_the_field(tmp_path, capsys, case):
    text, field = case
    f = tmp_path / "bad.toml"
    f.write_text(text)
    capsys.readouterr()
    code = main(["scenarios", "validate", str(f)])
    err = capsys.readouterr().err
    assert code == 2, text
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert field in lines[0], (field, lines[0])
    assert "Traceback" not in err
