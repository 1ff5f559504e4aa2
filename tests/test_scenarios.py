"""Scenario files: built-ins load, errors are one line with exit code 2, external plants work."""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from c3d_asv.cli import main
from c3d_asv.errors import ScenarioError
from c3d_asv.experiments.scenario import builtin_names, load_scenario
from c3d_asv.experiments.study import load_tests
from c3d_asv.vessel import Configuration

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


HULL_DRAG = "[[changes]]\nkind = \"hull_drag\"\ntime_s = 70.0\n"


@pytest.mark.parametrize(
    "extra, field",
    [
        ("[vessel]\noverrides = { mass = -3.0 }\n", "vessel.overrides.mass: must be in [0.5, 1000000.0]"),
        # values that once gave tracebacks or a diverging simulation (xg**2 overflowed in the
        # inertia check; mass 1e-300 and x_u 1e300 made the run NaN; a delay of 1e300 s)
        ("[vessel]\noverrides = { xg = 1e300 }\n", "vessel.overrides.xg: must be in [-500.0, 500.0]"),
        ("[vessel]\noverrides = { mass = 1e-300 }\n", "vessel.overrides.mass: must be in [0.5"),
        ("[vessel]\noverrides = { x_u = 1e300 }\n", "vessel.overrides.x_u: must be in [0.0, 10000000.0]"),
        ("[vessel]\noverrides = { input_delay_s = 1e300 }\n", "vessel.overrides.input_delay_s: must be in [0.0, 10.0]"),
        ("[vessel]\noverrides = { engine_y = -6.0 }\n", "|engine_y| <= 4.9 m"),   # off the hull
        ("[vessel]\noverrides = { name = nan }\n", "vessel.overrides.name: unknown parameter"),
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
        ("[controller.outer]\nnope = 1.0\n", "controller.outer.nope"),
        ("[controller.outr]\nk_x = 1.0\n", "controller.outr"),
        ("[controller.outer]\nk_x = -1.0\n", "outer.k_x"),
        ("[controller.outer]\nk_x = \"fast\"\n", "controller.outer.k_x"),
        ("[controller.lqr]\nq = [1.0, 2.0]\n", "lqr.q"),
        ("[controller.lqr]\nq = [1.0, true, 2.0]\n", "controller.lqr.q"),
        ("[controller.supervisor]\nprior_weights = []\n", "controller.supervisor.prior_weights"),
        ("[controller.supervisor]\ndetector = 1\n", "controller.supervisor.detector"),
        ("[controller]\nouter = 3\n", "controller.outer"),
        ("[controller.calibration]\nweather = \"stormy\"\n", "calibration.weather"),
        # sizes that hung or failed late (a calibration run of 1e300 s never ended)
        ("[controller.calibration]\nrun_s = 1e300\n", "calibration.run_s: must be a number in (0, 3600] s"),
        ("[controller.calibration]\nfalse_alarms_per_hour = 1e300\n",
         "calibration.false_alarms_per_hour: must be a number in (0, 60] 1/h"),
        ("[controller.cascade]\nvelocity_lowpass_s = 1e300\n", "cascade.velocity_lowpass_s: must be a number in [0, 10] s"),
        ("[controller.cascade]\nstale_after_s = 1e300\n", "cascade.stale_after_s: must be a number in (0, 60] s"),
        ("[controller.supervisor]\nwatch_relearning = 1\n", "supervisor.watch_relearning"),
        # hull_drag: the factors' range is in the message, open at 0
        (HULL_DRAG + "surge_factor = -1.0\n", "changes.surge_factor: must be in (0.0, 10.0], got -1.0"),
        (HULL_DRAG + "surge_factor = 11\n", "changes.surge_factor: must be in (0.0, 10.0], got 11"),
        (HULL_DRAG + "yaw_factor = 0.0\n", "changes.yaw_factor: must be in (0.0, 10.0], got 0.0"),
        (HULL_DRAG, "changes.surge_factor: at least one of surge_factor, sway_factor, yaw_factor must differ from 1"),
        (HULL_DRAG + "surge_factor = 1.0\nsway_factor = 1.0\nyaw_factor = 1.0\n", "must differ from 1"),
        (HULL_DRAG + "side = \"port\"\nsurge_factor = 2.0\n", "changes.0.side: not a field of kind 'hull_drag'"),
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


def test_a_run_longer_than_a_day_is_refused_in_one_line(tmp_path, capsys):
    """``duration_s`` has the bound of ``c3d run --duration``: one day (the run log holds every step)."""
    f = tmp_path / "long.toml"
    f.write_text(GOOD.replace("duration_s = 30.0", "duration_s = 1e9"))
    assert main(["scenarios", "validate", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "duration_s" in err[0] and "86400" in err[0]
    f.write_text(GOOD.replace("duration_s = 30.0", "duration_s = 86400.0"))
    assert load_scenario(f).duration_s == 86400.0


def _error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("c3d: error: ") and "Traceback" not in err[0], err
    return err[0]


def test_show_refuses_what_is_neither_a_built_in_nor_a_text_file(tmp_path, capsys):
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    nul = tmp_path / "nul.toml"
    nul.write_bytes(b"name = \"x\"\x00\n")
    for arg, says in (("bogusname", "neither a built-in scenario (motor, "), (str(folder), "not a file"),
                      (str(binary), "not a UTF-8 text file"), (str(nul), "not a text file")):
        assert main(["scenarios", "show", arg]) == 2
        line = _error_line(capsys)
        assert arg in line and says in line, line
    assert main(["scenarios", "show", "nominal"]) == 0 and 'name = "nominal"' in capsys.readouterr().out


FLEET_WITHOUT_VESSELS = """
name = "harbour"
duration_s = 100.0
[fleet]
safety_radius_m = 6.0
"""


def test_a_fleet_file_without_vessels_is_called_one(tmp_path, capsys):
    """A ``[fleet]`` table without ``[[vessels]]``: the fleet loader's message, not a scenario's
    ``goal: Field required``."""
    f = tmp_path / "fleet.toml"
    f.write_text(FLEET_WITHOUT_VESSELS)
    assert main(["scenarios", "validate", str(f)]) == 2
    line = _error_line(capsys)
    assert "vessels: must be one or more [[vessels]] tables" in line and "goal" not in line


def test_the_backseat_asks_for_a_vessel_of_a_fleet_file(capsys):
    from c3d_asv.ros.runtime import ros_available

    if not ros_available():
        pytest.skip("the backseat checks for ROS first")
    crossing = Path(__file__).resolve().parents[1] / "docs" / "examples" / "fleets" / "crossing.toml"
    assert main(["ros", "backseat", "--controller", "pid", "--scenario", str(crossing)]) == 2
    line = _error_line(capsys)
    assert "is a fleet file" in line and "--vessel NAME" in line and "alpha, bravo, charlie" in line


def test_hull_drag_file_loads_with_the_other_factors_at_one(tmp_path):
    from c3d_asv.vessel import HullDrag

    f = tmp_path / "s.toml"
    f.write_text(GOOD + HULL_DRAG + "surge_factor = 3.0\nyaw_factor = 1.5\n")
    (change,) = load_scenario(f).changes
    assert change == HullDrag(time_s=70.0, surge_factor=3.0, sway_factor=1.0, yaw_factor=1.5)
    assert change.apply(change.apply(Configuration())).drag_factor == (9.0, 1.0, 2.25)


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


def test_controller_tables_set_the_controllers_of_a_run(tmp_path, capsys):
    """``[controller.<part>]`` replaces plain fields of the controller settings for every run of
    the file (``c3d run``, the study, the ROS backseat); here a lower surge limit for the outer
    loop, which the closed loop on the simulator then keeps."""
    import json

    from c3d_asv.experiments.run import run_scenario
    from c3d_asv.experiments.study import build_controller

    slow = tmp_path / "slow.toml"
    slow.write_text(GOOD.replace("duration_s = 30.0", "duration_s = 40.0").replace("x_m = 5.0", "x_m = 20.0")
                    + "[controller.outer]\nu_max = 0.25\n[controller.oracle_lqr]\nq = [2.0, 0.0, 40.0]\n")
    fast = tmp_path / "fast.toml"
    fast.write_text(GOOD.replace("duration_s = 30.0", "duration_s = 40.0").replace("x_m = 5.0", "x_m = 20.0"))
    speeds = {}
    for f in (slow, fast):
        scn = load_scenario(f)
        plant = scn.make_plant()
        ctl = build_controller("oracle", scenario=scn, plant=plant, seed=0)
        res = run_scenario(scn, ctl, seed=0, plant=plant)
        speeds[f.stem] = float(np.max(res.true_nu[:, 0]))
        assert (ctl.outer.params.u_max, ctl.inner.params.q) == (
            (0.25, (2.0, 0.0, 40.0)) if f is slow else (0.6, (2.0, 0.0, 80.0)))
    assert speeds["slow"] < 0.33 < 0.45 < speeds["fast"], speeds
    assert main(["run", str(slow), "--controller", "oracle", "--seed", "0", "--out", str(tmp_path / "r")]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["reached_at_s"] is None or shown["reached_at_s"] > 0


def test_calibration_table_sets_where_the_detector_is_calibrated(tmp_path, monkeypatch):
    """``[controller.calibration]`` reaches the ``c3d`` controller of a study run and of the ROS
    backseat unless the command line names the weather; ``c3d run`` and the backseat default to
    the file's setting."""
    import c3d_asv.control.factory as factory
    from c3d_asv.control.pid import PIDController
    from c3d_asv.experiments.study import build_controller
    from c3d_asv.ros.backseat import resolve_controller

    seen = []   # the settings the factory is asked to build c3d with (no training here)
    monkeypatch.setattr(factory, "make_controller",
                        lambda name, *, settings, **_: seen.append(settings) or PIDController())
    plain, tuning = tmp_path / "plain.toml", tmp_path / "tuning.toml"
    plain.write_text(GOOD)
    tuning.write_text(GOOD + "[controller.calibration]\nweather = \"tuning\"\nn_runs = 4\nlogs = \"a.npz\"\n"
                      + "[controller.cascade]\nvelocity_lowpass_s = 0.2\n")
    scn = load_scenario(tuning)
    plant = scn.make_plant()
    build_controller("c3d", scenario=scn, plant=plant, seed=0)
    build_controller("c3d", scenario=scn, plant=plant, seed=0, detector_weather="operating", detector_logs="b.npz")
    build_controller("c3d", scenario=load_scenario(plain), plant=plant, seed=0)
    resolve_controller("c3d", plant=plant, settings=scn.controller_settings())
    resolve_controller("c3d", plant=plant, settings=scn.controller_settings(), velocity_lowpass_s=0.0,
                       detector_logs="c.npz")
    # a file named in the scenario file lies next to it; one given on the command line is as given
    near = str(tmp_path / "a.npz")
    assert [(s.calibration.weather, s.calibration.n_runs, s.calibration.logs) for s in seen] == [
        ("tuning", 4, near), ("operating", 4, "b.npz"), ("operating", 10, ""), ("tuning", 4, near),
        ("tuning", 4, "c.npz")]
    # the backseat keeps the file's cascade settings unless its option is given
    assert [s.cascade.velocity_lowpass_s for s in seen[3:]] == [0.2, 0.0]


def test_held_out_benchmark_files_load_with_distinct_names():
    """The held-out scenario files of ``benchmarks/held_out`` (README) stay valid scenario
    files, each changes the vessel or, unchanged, is there for its weather (its false alarms
    count), and they can share one study."""
    folder = Path(__file__).resolve().parents[1] / "benchmarks" / "held_out"
    files = sorted(str(p) for p in folder.glob("*.toml"))
    assert len(files) >= 15
    scenarios = load_tests(files)
    assert all(sc.changes or sc.environment.wind.speed_mps > 0.0 for sc in scenarios)
    assert any(not sc.changes for sc in scenarios)
    assert not {sc.name for sc in scenarios} & set(builtin_names())


def test_the_sweep_benchmark_draws_valid_scenarios_that_span_what_it_says(tmp_path):
    """``benchmarks/sweep.py``: 40 drawn files are valid scenarios, the vessels span small to
    large, some start on the goal, some run longer for a far goal, and every change kind and
    some sensor faults appear (the README quotes what it measured on them)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "sweep", Path(__file__).resolve().parents[1] / "benchmarks" / "sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    scenarios = []
    for k in range(40):
        path = tmp_path / f"s{k}.toml"
        path.write_text(sweep.scenario(k, duration_s=200.0))
        scenarios.append(load_scenario(path))
    masses = [sc.params.mass for sc in scenarios]
    assert min(masses) < 100.0 < 600.0 < max(masses)
    assert any(sc.goal[:2] == (0.0, 0.0) for sc in scenarios)
    assert any(sc.duration_s > 200.0 for sc in scenarios)
    kinds = {type(c).__name__ for sc in scenarios for c in sc.changes}
    assert len(kinds) == 5 and any(sc.faults for sc in scenarios)
    assert {sc.name for sc in scenarios} == {f"sweep{k:03d}" for k in range(40)}


EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "docs" / "examples").glob("*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_every_example_file_loads_and_builds_its_plant(path, monkeypatch):
    """The files users copy from stay valid as the format evolves, and say what they claim."""
    monkeypatch.syspath_prepend(str(path.parent))      # own_boat.toml's plant module lives beside it
    sc = load_scenario(path)
    plant = sc.make_plant()
    assert sc.name == path.stem and sc.duration_s > 0 and plant.control_dt > 0
    if path.stem == "own_boat":
        # a plant of its own: damaged during the run, undamaged as the nominal vessel
        assert sc.plant_path == "own_boat:OwnBoat" and plant.change_times_s == [60.0]
        assert sc.make_plant(changes=False).change_times_s == []
        plant.reset(seed=0)
        for _ in range(300):
            obs = plant.step((0.5, 0.5))
        assert 1.0 < obs.nu[0] < 2.0 and abs(obs.nu[2]) < 0.05      # straight ahead at half throttle
    if path.stem == "slow_sensors":
        assert sc.sensors.pose_rate_hz == 1.0 and sc.sensors.velocity_rate_hz == 5.0
        obs = [plant.reset(seed=0)] + [plant.step((0.3, 0.3)) for _ in range(20)]
        assert len({o.pose_stamp for o in obs}) == 3       # fixes at 0, 1 and 2 s
        assert len({o.velocity_stamp for o in obs}) == 11  # every 0.2 s
