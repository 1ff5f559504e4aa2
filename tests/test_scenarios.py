"""Scenario files: built-ins load, errors are one line with exit code 2, external plants work."""

from __future__ import annotations

import math
import sys
import textwrap

import numpy as np
import pytest

from c3d_asv.cli import main
from c3d_asv.errors import ScenarioError
from c3d_asv.experiments.scenario import builtin_names, load_scenario

PAPER = {"nominal", "motor", "motor_rudder", "motor_rudder_load", "real_nominal", "real_motor",
         "real_motor_trim", "real_motor_trim_sandbag"}

GOOD = """
name = "t"
duration_s = 30.0
[goal]
x_m = 5.0
y_m = 1.0
heading_deg = 30.0
"""


def test_paper_scenarios_are_built_in():
    assert PAPER <= set(builtin_names())
    motor = load_scenario("motor_rudder_load")
    kinds = sorted(c.kind for c in motor.changes)
    assert kinds == ["added_load", "motor_efficiency", "thruster_angle"]
    assert all(c.time_s == 2.0 for c in motor.changes)
    assert load_scenario("real_motor_trim").manual_retrain_s == (1.0,)


def test_good_file_loads_in_radians(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD)
    s = load_scenario(f)
    assert s.goal == pytest.approx((5.0, 1.0, math.radians(30.0)))
    assert main(["scenarios", "validate", str(f)]) == 0


@pytest.mark.parametrize(
    "extra, field",
    [
        ("[vessel]\noverrides = { mass = -3.0 }\n", "vessel.mass"),
        ("[[changes]]\nkind = \"explode\"\ntime_s = 1.0\n", "changes.0.kind"),
        ("[[changes]]\nkind = \"motor_efficiency\"\ntime_s = 1.0\nside = \"port\"\n", "changes.0.factor"),
        ("[[changes]]\nkind = \"motor_efficiency\"\ntime_s = 1.0\nside = \"up\"\nfactor = 0.5\n", "changes.0.side"),
        ("[sensors]\nposition_std_m = nan\n", "sensors.position_std_m"),
        ("[vessel]\nplant = \"no_such_module_xyz:Boat\"\n", "vessel.plant"),
        ("[simulation]\nphysics_dt_s = 0.03\n", "simulation.control_dt_s"),
        ("colour = \"red\"\n", "colour"),
    ],
)
def test_bad_files_give_one_line_naming_the_field(tmp_path, capsys, extra, field):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD + extra)
    code = main(["scenarios", "validate", str(f)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert field in err
    assert "Traceback" not in err


def test_external_plant_by_import_path(tmp_path, monkeypatch):
    mod = tmp_path / "myboat.py"
    mod.write_text(textwrap.dedent("""
        from c3d_asv.vessel import Simulator, wamv16
        from dataclasses import replace
        class Heavy(Simulator):
            def __init__(self, *, extra_kg=0.0):
                super().__init__(params=replace(wamv16(), mass=258.0 + extra_kg, izz=900.0))
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    f = tmp_path / "s.toml"
    f.write_text(GOOD + "[vessel]\nplant = \"myboat:Heavy\"\nplant_kwargs = { extra_kg = 100.0 }\n")
    plant = load_scenario(f).make_plant()
    plant.reset(seed=0)
    assert plant.params.mass == pytest.approx(358.0)
    obs = plant.step((0.5, 0.5))
    assert np.all(np.isfinite(obs.eta))
    sys.modules.pop("myboat", None)


def test_unknown_builtin_lists_known_ones():
    with pytest.raises(ScenarioError, match="nominal"):
        load_scenario("does_not_exist")
