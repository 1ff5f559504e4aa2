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
        ("[vessel.thrust]\nforward_n = 0.0\nreverse_n = 10.0\n", "vessel.thrust.forward_n"),
        ("[vessel.thrust]\nforward_n = 40.0\n", "vessel.thrust.reverse_n"),
        ("[vessel.thrust]\nforward_n = 40.0\nreverse_n = -5.0\n", "vessel.thrust.reverse_n"),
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


def test_thrust_table_gives_another_motor_the_same_curve_shape(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD + "[vessel]\noverrides = { mass = 35.0, izz = 9.0, xg = 0.0 }\n"
                 "[vessel.thrust]\nforward_n = 40.0\nreverse_n = 20.0\n")
    scenario = load_scenario(f)
    curve, base = scenario.params.curve, load_scenario("nominal").params.curve
    assert float(curve.thrust(1.0)) == pytest.approx(40.0)
    assert float(curve.thrust(-1.0)) == pytest.approx(-20.0)
    cmds = np.linspace(-1.0, 1.0, 41)
    fwd, rev = cmds > 0.01, cmds <= 0.01
    # same dead band and S-shape: each branch is the preset's, scaled
    np.testing.assert_allclose(curve.thrust(cmds)[fwd] / 40.0, base.thrust(cmds)[fwd] / float(base.thrust(1.0)),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(curve.thrust(cmds)[rev] / 20.0, base.thrust(cmds)[rev] / -float(base.thrust(-1.0)),
                               rtol=1e-12, atol=1e-12)
    # the simulator uses it: full thrust on both motors from rest accelerates 35 kg by 80 N
    plant = scenario.make_plant()
    plant.reset(seed=0)
    for _ in range(20):            # past the input delay and the thrust lag
        plant.step((1.0, 1.0))
    assert float(np.sum(plant.truth.thrust)) == pytest.approx(80.0, rel=0.05)
    one_way = load_scenario("nominal").params.curve.scaled(forward_n=40.0, reverse_n=0.0)
    assert float(one_way.thrust(-1.0)) == 0.0 and float(one_way.thrust(0.6)) > 0.0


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
