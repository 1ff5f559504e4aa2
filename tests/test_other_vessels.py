"""C3D on a vessel that no built-in scenario has: the example small catamaran.

Closed loop on the simulator: the nominal model, the detector threshold and the oracle are made
for that vessel (35 kg, 40 N motors, a yaw time constant four times shorter than the WAM-V's)
by the same code paths as for the WAM-V, with the default settings.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from c3d_asv.control.factory import make_controller
from c3d_asv.experiments.run import run_scenario
from c3d_asv.experiments.scenario import scenario_from_dict

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "small_catamaran.toml"


@pytest.fixture(scope="module")
def unchanged(tmp_path_factory):
    """The example vessel without its motor change, and a cache folder of its own."""
    data = tomllib.loads(EXAMPLE.read_text())
    data.pop("changes")
    data["name"] = "small_catamaran_unchanged"
    return scenario_from_dict(data, source=str(EXAMPLE)), tmp_path_factory.mktemp("cache")


def test_example_vessel_is_the_small_one():
    data = tomllib.loads(EXAMPLE.read_text())
    s = scenario_from_dict(data, source=str(EXAMPLE))
    assert s.params.mass == 35.0
    assert float(s.params.curve.thrust(1.0)) == pytest.approx(40.0)
    assert [c.kind for c in s.changes] == ["motor_efficiency"]


def test_c3d_keeps_station_on_the_small_vessel_without_false_alarms(unchanged):
    """C3D nominal reaches the goal and holds it within 1.5 m and 5 deg over the paper's window,
    and C3D (detector on, calibrated for this vessel) raises no alarm on the unchanged vessel
    in 200 s, so it flies exactly as C3D nominal."""
    scenario, cache = unchanged
    out = {}
    for name in ("c3d-nominal", "c3d"):
        plant = scenario.make_plant()
        ctl = make_controller(name, plant=plant, cache_dir=cache)
        res = run_scenario(scenario, ctl, seed=3, plant=plant)
        assert np.all(np.isfinite(res.commands)) and np.abs(res.commands).max() <= 1.0
        out[name] = res.metrics
    m = out["c3d-nominal"]
    assert m["reached_at_s"] is not None and m["reached_at_s"] < 60.0, m["reached_at_s"]
    assert m["mean_distance_error_m"] < 1.5, m["mean_distance_error_m"]
    assert m["mean_heading_error_deg"] < 5.0, m["mean_heading_error_deg"]
    c = out["c3d"]
    assert c["false_alarms"] == 0 and c["detection_times_s"] == [] and c["retrains"] == []
    assert c["mean_distance_error_m"] == pytest.approx(m["mean_distance_error_m"], abs=1e-9)
