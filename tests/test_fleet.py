"""Fleets: the give-way rule, fleet files, and fleet runs closed on the simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from c3d_asv.cli import main
from c3d_asv.control.factory import make_controller
from c3d_asv.control.outer import LyapunovOuterLoop, OuterLoopParams
from c3d_asv.errors import C3DInputError, ScenarioError
from c3d_asv.experiments.run import run_scenario
from c3d_asv.fleet import SeparationParams, SeparationRule, closest_approach, fleet_from_dict, run_fleet

E = 0.0            # goal heading east, rad
N = math.pi / 2    # north


def _fleet(vessels, **top):
    data = {"name": "f", "duration_s": 120.0, "vessels": vessels, **top}
    return fleet_from_dict(data)


def _vessel(name, start, goal, heading_deg=0.0, **extra):
    return {"name": name, "initial": {"x_m": start[0], "y_m": start[1], "heading_deg": heading_deg},
            "goal": {"x_m": goal[0], "y_m": goal[1], "heading_deg": heading_deg}, **extra}


# ---------------------------------------------------------------------------------- the rule
def test_the_closest_approach_matches_a_fine_sampling_of_the_straight_tracks():
    rng = np.random.default_rng(3)
    ts = np.linspace(0.0, 15.0, 30001)
    for _ in range(50):
        p, w = rng.normal(scale=10.0, size=2), rng.normal(size=2)
        sampled = np.min(np.hypot(p[0] + w[0] * ts, p[1] + w[1] * ts))
        assert closest_approach(p, w, horizon_s=15.0) == pytest.approx(sampled, abs=1e-3)


def test_on_crossing_tracks_the_vessel_listed_second_waits_out_of_the_first_ones_track():
    params = SeparationParams(safety_radius_m=6.0)
    rule = SeparationRule(goals=[(30.0, 0.0, E), (0.0, 30.0, N)], params=params)
    orders = rule.update(t=0.0, positions=[(-10.0, 0.0), (0.0, -3.0)], velocities=[(1.0, 0.0), (0.0, 1.0)])
    assert orders[0].kind == "goal" and orders[0].goal == (30.0, 0.0, E)
    assert orders[1].kind == "wait" and orders[1].other == 0
    wx, wy, wpsi = orders[1].goal
    assert wpsi == N                                   # it waits at its own goal heading
    assert abs(wy - 0.0) >= 1.5 * 6.0 - 1e-9           # out of vessel 0's track (the line y = 0)
    assert wx == pytest.approx(0.0)                    # moved square to that track only


def test_a_vessel_goes_round_one_on_station_on_its_own_side_and_back_to_its_goal_once_abeam():
    params = SeparationParams(safety_radius_m=5.0, clear_s=2.0)
    rule = SeparationRule(goals=[(0.0, 0.0, E), (40.0, 1.0, E)], params=params)
    p0 = (0.3, -0.2)                                   # vessel 0 holds station at its goal
    x = np.array([-30.0, 1.0])                         # vessel 1 heads east, just north of vessel 0
    kinds = []
    for k in range(700):
        o = rule.update(t=0.1 * k, positions=[p0, x], velocities=[(0.0, 0.0), (0.6, 0.0)])
        assert o[0].kind == "goal"                     # on station: never gives way
        kinds.append(o[1].kind)
        if o[1].kind == "detour":
            gx, gy, _ = o[1].goal
            assert math.hypot(gx, gy) >= 1.25 * 5.0 * 1.15 - 1e-9   # outside the circle round its goal
            assert gy > p0[1]                          # on the side it was already on (north)
            x = x + 0.06 * (np.array([gx, gy]) - x) / np.hypot(*(np.array([gx, gy]) - x))
        else:
            x = x + np.array([0.06, 0.0]) if x[0] < 40.0 else x
    assert "detour" in kinds
    assert kinds[-1] == "goal"                         # back to its own goal after passing
    resumed = len(kinds) - kinds[::-1].index("detour")
    assert resumed < 700 and x[0] > 0.0                # resumed once its straight line clears the circle


def test_a_resume_waits_for_the_conflict_to_stay_gone_for_clear_s():
    params = SeparationParams(safety_radius_m=6.0, clear_s=3.0)
    rule = SeparationRule(goals=[(30.0, 0.0, E), (0.0, 30.0, N)], params=params)
    rule.update(t=0.0, positions=[(-10.0, 0.0), (0.0, -3.0)], velocities=[(1.0, 0.0), (0.0, 1.0)])
    far = [(200.0, 0.0), (0.0, -3.0)]                  # vessel 0 now far away: no conflict
    assert rule.update(t=1.0, positions=far, velocities=[(1.0, 0.0), (0.0, 0.0)])[1].kind == "wait"
    assert rule.update(t=3.9, positions=far, velocities=[(1.0, 0.0), (0.0, 0.0)])[1].kind == "wait"
    assert rule.update(t=4.0, positions=far, velocities=[(1.0, 0.0), (0.0, 0.0)])[1].kind == "goal"


def test_a_vessel_restricted_by_its_excitation_has_right_of_way_over_one_listed_before_it():
    params = SeparationParams(safety_radius_m=6.0)
    rule = SeparationRule(goals=[(30.0, 0.0, E), (0.0, 30.0, N)], params=params)
    orders = rule.update(t=0.0, positions=[(-4.0, 0.0), (0.0, 0.0)], velocities=[(0.8, 0.0), (0.3, -0.4)],
                         restricted=[False, True])
    assert orders[1].kind == "goal"
    assert orders[0].kind == "wait" and orders[0].other == 1
    wx, wy, _ = orders[0].goal
    assert math.hypot(wx, wy) == pytest.approx(1.5 * 6.0)   # backed off to 1.5 safety radii from it


def test_a_lost_fix_keeps_the_orders_and_puts_no_nan_in_a_goal():
    rule = SeparationRule(goals=[(30.0, 0.0, E), (0.0, 30.0, N)], params=SeparationParams())
    orders = rule.update(t=0.0, positions=[(math.nan, 0.0), (0.0, -3.0)], velocities=[(math.nan, 0.0), (0.0, 1.0)])
    assert [o.kind for o in orders] == ["goal", "goal"]
    assert all(np.all(np.isfinite(o.goal)) for o in orders)


def test_a_new_goal_forgets_the_outer_loops_mode_and_keeps_its_drift_estimate():
    loop = LyapunovOuterLoop(params=OuterLoopParams())
    for k in range(400):      # hold station at the goal heading while drifting sideways at 5 cm/s
        loop.reference(eta=(0.2, 0.1, 0.0), nu=(0.0, 0.05, 0.0), goal=(0.0, 0.0, 0.0), t=0.1 * k)
    assert loop.mode == "near"
    drift = loop._drift.drift_mps
    assert drift == pytest.approx(0.05, rel=0.05)
    loop.retarget()
    assert loop.mode is None and loop._drift.drift_mps == drift
    loop.reset()
    assert loop._drift.drift_mps == 0.0


# ---------------------------------------------------------------------------------- fleet files
@pytest.mark.parametrize("data, field", [
    ({"name": "f", "duration_s": 10.0, "vessels": [_vessel("a", (0, 0), (5, 0)), _vessel("b", (0, 9), (5, 9))]},
     "vessels.1.goal"),                                                  # goals 9 m apart < 2 x 6 m
    ({"name": "f", "duration_s": 10.0, "vessels": [_vessel("a", (0, 0), (5, 0))], "wind": {}}, "wind"),
    ({"name": "f", "duration_s": 10.0, "vessels": [_vessel("a", (0, 0), (5, 0), environment={})]},
     "vessels.0.environment"),
    ({"name": "f", "duration_s": 10.0, "vessels": [_vessel("a", (0, 0), (5, 0)), _vessel("a", (0, 0), (50, 0))]},
     "vessels.1.name"),
    ({"name": "f", "duration_s": 10.0, "fleet": {"safety_radius_m": -1.0}, "vessels": [_vessel("a", (0, 0), (5, 0))]},
     "fleet.safety_radius_m"),
    ({"name": "f", "duration_s": 10.0, "vessels": []}, "vessels"),
    ({"name": "f", "duration_s": 10.0, "vessels": [_vessel("a", (0, 0), (5, 0), changes=[{"kind": "nope"}])]},
     "vessels.0: changes.0.kind"),
])
def test_a_bad_fleet_file_is_refused_in_one_line_naming_the_field(data, field, tmp_path, capsys):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")) as err:
        fleet_from_dict(data, source="x.toml")
    assert "\n" not in str(err.value)
    path = tmp_path / "bad.toml"
    lines = [f'name = "{data["name"]}"', f'duration_s = {data["duration_s"]}']
    path.write_text("\n".join(lines) + "\n" + _toml_tail(data), encoding="utf-8")
    code = main(["fleet", str(path), "--controller", "pid", "--out", str(tmp_path / "out")])
    err_text = capsys.readouterr().err.strip()
    assert code == 2 and len(err_text.splitlines()) == 1 and field.split(".")[0] in err_text
    assert not (tmp_path / "out").exists()



@pytest.mark.parametrize("name", ["..", ".", "fleet.json", "fleet.png", "a\x00b", "a\tb", "al pha", "1boat", "",
                                  "\u00e9t\u00e9", "a" * 65])
def test_a_vessel_name_unfit_for_a_folder_or_a_ros_namespace_is_refused_before_the_run(name, tmp_path, capsys):
    """A vessel's name names its folder under ``--out`` and its ROS namespace: ``..`` wrote the
    vessel's run files beside the output folder, ``fleet.json`` failed only after the whole run,
    a NUL gave a traceback, and a space or a leading digit passed ``c3d fleet`` but not the ROS
    nodes."""
    data = {"name": "f", "duration_s": 10.0, "vessels": [_vessel(name, (0, 0), (5, 0)), _vessel("b", (0, 30), (5, 30))]}
    with pytest.raises(ScenarioError, match=r"vessels\.0\.name: must be 1 to 64 letters, digits and underscores"):
        fleet_from_dict(data, source="x.toml")
    path = tmp_path / "bad.toml"
    path.write_text('name = "f"\nduration_s = 10.0\n' + _toml_tail(data), encoding="utf-8")
    out = tmp_path / "runs" / "out"
    code = main(["fleet", str(path), "--controller", "pid", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "vessels.0.name" in err
    assert not (tmp_path / "runs").exists()


def test_a_fleet_or_scenario_name_with_control_characters_is_refused(tmp_path, capsys):
    """A tab or NUL in a name reached the figure titles (font warnings on stderr)."""
    data = {"name": "f\tg", "duration_s": 10.0, "vessels": [_vessel("a", (0, 0), (5, 0))]}
    with pytest.raises(ScenarioError, match="name: must be .* without '/' or control characters"):
        fleet_from_dict(data, source="x.toml")
    path = tmp_path / "s.toml"
    path.write_text('name = "a\\u0000b"\nduration_s = 10.0\n[goal]\nx_m = 1.0\n', encoding="utf-8")
    assert main(["scenarios", "validate", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "name" in err[0] and "control characters" in err[0]

def _toml_tail(data) -> str:
    """The rest of ``data`` as TOML (enough of TOML for these cases)."""
    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, str):
            return json.dumps(v)
        return repr(float(v)) if isinstance(v, (int, float)) else str(v)
    out = []
    for key in ("wind", "fleet"):
        if key in data:
            out.append(f"[{key}]\n" + "".join(f"{k} = {value(v)}\n" for k, v in data[key].items()))
    if not data["vessels"]:
        out.insert(0, "vessels = []\n")
    for v in data["vessels"]:
        out.append("[[vessels]]\n" + "".join(f"{k} = {value(x)}\n" for k, x in v.items()))
    return "".join(out)


# ---------------------------------------------------------------------------------- fleet runs
def _controllers(fleet, name, seed=0):
    plants = fleet.make_plants(seed=seed)
    return plants, [make_controller(name, plant=p, vessel=s.params, settings=s.controller_settings())
                    for p, s in zip(plants, fleet.vessels)]


@pytest.mark.parametrize("controller", ["pid", "c3d-nominal"])
def test_on_crossing_tracks_the_rule_keeps_the_safety_radius_that_they_break_without_it(controller):
    fleet = _fleet([_vessel("a", (0.0, 0.0), (36.0, 0.0)),
                    _vessel("b", (18.0, -18.0), (18.0, 18.0), heading_deg=90.0)],
                   environment={"wind": {"speed_mps": 2.0, "direction_deg": 200.0}})
    seps = {}
    for give_way in (False, True):
        plants, ctrls = _controllers(fleet, controller, seed=1)
        res = run_fleet(fleet, controllers=ctrls, seed=1, separation=give_way, plants=plants)
        seps[give_way] = res.metrics["min_separation_m"]
        assert res.metrics["all_reached"]
        if give_way:
            assert sum(res.metrics["give_way"]["b"].values()) >= 1 and res.metrics["give_way"]["a"]["wait"] == 0
            assert res.metrics["time_below_safety_s"] == 0.0
    assert seps[False] < 3.0                      # without the rule they meet at the crossing
    assert seps[True] >= 6.0                      # the safety radius


def test_a_vessel_goes_round_one_holding_station_in_its_track_on_the_simulator():
    fleet = _fleet([_vessel("holder", (20.0, 0.5), (20.0, 0.0)),
                    _vessel("mover", (0.0, 1.0), (40.0, 1.0))])
    plants, ctrls = _controllers(fleet, "c3d-nominal", seed=2)
    res = run_fleet(fleet, controllers=ctrls, seed=2, plants=plants)
    m = res.metrics
    assert m["give_way"]["mover"]["detour"] >= 1 and m["give_way"]["holder"] == {"wait": 0, "detour": 0}
    assert m["min_separation_m"] >= 6.0
    assert m["vessels"]["mover"]["reached_at_s"] is not None
    assert m["vessels"]["holder"]["mean_distance_error_m"] < 1.5


def test_vessels_far_apart_score_as_their_single_runs_with_the_same_seeds():
    fleet = _fleet([_vessel("a", (0.0, 0.0), (10.0, 5.0)), _vessel("b", (200.0, 0.0), (190.0, -5.0))],
                   duration_s=80.0, environment={"wind": {"speed_mps": 2.0, "gust_std_mps": 0.3}})
    plants, ctrls = _controllers(fleet, "pid", seed=5)
    res = run_fleet(fleet, controllers=ctrls, seed=5, plants=plants)
    assert res.orders == []
    for i, scenario in enumerate(fleet.vessels):
        plant = scenario.make_plant(weather_seed=5)   # the fleet's shared weather
        single = run_scenario(scenario, make_controller("pid", plant=plant), seed=5 + i, plant=plant)
        np.testing.assert_array_equal(single.true_eta, res.runs[i].true_eta)
        assert single.metrics["mean_distance_error_m"] == res.metrics["vessels"][["a", "b"][i]]["mean_distance_error_m"]


@pytest.mark.parametrize("shared", [True, False])
def test_vessels_of_a_fleet_feel_the_same_gusts_unless_told_otherwise(shared):
    fleet = _fleet([_vessel("a", (0.0, 0.0), (10.0, 0.0)), _vessel("b", (0.0, 40.0), (10.0, 40.0))],
                   fleet={"shared_weather": shared},
                   environment={"wind": {"speed_mps": 4.0, "direction_deg": 30.0, "gust_std_mps": 1.0}})
    assert fleet.shared_weather is shared
    plants = fleet.make_plants(seed=3)
    drift = []
    for i, plant in enumerate(plants):                 # no thrust: the wind alone moves them
        plant.reset(seed=3 + i, initial_pose=fleet.vessels[i].initial_pose)
        path = []
        for _ in range(300):
            plant.step((0.0, 0.0))
            path.append(plant.truth.nu.copy())
        drift.append(np.array(path))
    gap = float(np.max(np.abs(drift[0] - drift[1])))
    assert np.max(np.abs(drift[0])) > 0.05           # the wind moved them
    if shared:
        assert gap < 1e-12                            # the same gusts (their sensor noise differs)
    else:
        assert gap > 1e-3


def test_c3d_fleet_writes_the_fleet_and_every_vessels_files(tmp_path, capsys):
    from c3d_asv.fleet.scenario import load_fleet

    example = Path(__file__).parents[1] / "docs" / "examples" / "fleets" / "crossing.toml"
    assert len(load_fleet(example).vessels) == 3
    assert main(["scenarios", "validate", str(example)]) == 0
    assert "3 vessels (alpha, bravo, charlie)" in capsys.readouterr().out
    code = main(["fleet", str(example), "--controller", "pid", "--duration", "40", "--out", str(tmp_path)])
    assert code == 0
    shown = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "fleet.json").read_text())
    assert saved["min_separation_m"] == shown["min_separation_m"] > 0.0
    assert set(saved["vessels"]) == {"alpha", "bravo", "charlie"}
    assert (tmp_path / "fleet.png").stat().st_size > 10_000
    for name in ("alpha", "bravo", "charlie"):
        assert json.loads((tmp_path / name / "metrics.json").read_text())["scenario"] == f"crossing/{name}"
        assert (tmp_path / name / "log.csv").stat().st_size > 0
        assert (tmp_path / name / "trajectory.png").stat().st_size > 0


def test_a_new_goal_mid_run_keeps_c3ds_model_and_detector_where_a_reset_drops_them():
    """What the fleet's give-way orders and the ROS backseat's goal topic rely on."""
    from c3d_asv.vessel import Simulator

    sim = Simulator()
    sup = make_controller("c3d", plant=sim)
    obs = sim.reset(seed=0)
    sup.reset(goal=(10.0, 0.0, 0.0))
    for _ in range(30):
        obs = sim.step(sup.command(obs))
    assert sup.install_model(sup.model) and sup.model_version == 1
    detector = sup.detector
    sup.set_goal(goal=(0.0, 10.0, 1.0))
    assert sup.cascade.goal == (0.0, 10.0, 1.0) and sup.model_version == 1 and sup.detector is detector
    for _ in range(10):
        a = sup.command(obs)
        assert np.all(np.isfinite(a))
        obs = sim.step(a)
    sup.reset(goal=(0.0, 10.0, 1.0))
    assert sup.model_version == 0 and sup.detector is not detector
    with pytest.raises(ScenarioError, match="goal"):
        sup.set_goal(goal=(0.0, math.nan, 0.0))
    sup.close()


def test_the_ros_coordinator_reads_the_excitation_from_the_status_and_ages_out_a_lost_fix():
    from c3d_asv.ros.fleet import FleetCoordinatorCore, FleetTopics

    fleet = _fleet([_vessel("a", (-10.0, 0.0), (30.0, 0.0)), _vessel("b", (0.0, -3.0), (0.0, 30.0), heading_deg=90.0)])
    core = FleetCoordinatorCore(fleet=fleet, timeout_s=1.0)
    assert [n for n, _ in core.tick(now=0.0)] == ["a", "b"] and core.tick(now=0.05) == []
    core.on_status("b", {"supervisor_state": "EXCITING"})      # b under its random walk: right of way
    core.on_state("a", eta=(-10.0, 0.0, 0.0), nu=(1.0, 0.0, 0.0), now=0.1)
    core.on_state("b", eta=(0.0, -3.0, N), nu=(0.2, 0.0, 0.0), now=0.1)
    changed = dict(core.tick(now=0.2))
    assert list(changed) == ["a"] and changed["a"].kind == "wait" and changed["a"].other == 1
    core.on_state("a", eta=(math.nan, 0.0, 0.0), nu=(1.0, 0.0, 0.0), now=0.3)   # ignored
    assert core.tick(now=0.4) == []
    status = core.status(now=5.0)                              # both fixes 4.9 s old
    assert status["vessels"]["a"]["kind"] == "wait" and not status["vessels"]["a"]["fresh"]
    assert status["vessels"]["b"]["restricted"] is True
    assert core.tick(now=5.0) == []                            # lost fixes keep their orders
    with pytest.raises(C3DInputError, match="not in the fleet"):
        core.on_state("c", eta=(0.0, 0.0, 0.0), nu=(0.0, 0.0, 0.0), now=5.0)
    with pytest.raises(C3DInputError, match=r"\{name\}"):
        FleetTopics(goal="/c3d/goal")


def test_a_fleet_vessel_takes_its_topics_under_its_name_unless_told_otherwise():
    import argparse

    from c3d_asv.ros.cli import add_nodes, _topics
    from c3d_asv.ros.config import Topics

    parser = argparse.ArgumentParser()
    add_nodes(parser.add_subparsers(dest="node"))
    args = parser.parse_args(["backseat", "--controller", "pid", "--vessel", "alpha",
                              "--status-topic", "/ops/alpha_status"])
    topics = _topics(args, vessel=args.vessel)
    assert topics.odom == "/alpha/wamv/sensors/position/p3d_wamv"     # the coordinator's default format
    assert topics.left_cmd == "/alpha/wamv/thrusters/left_thrust_cmd" and topics.goal == "/alpha/c3d/goal"
    assert topics.status == "/ops/alpha_status"                       # a topic given is taken as given
    assert _topics(parser.parse_args(["backseat", "--controller", "pid"])) == Topics()
    from c3d_asv.ros.fleet import FleetTopics

    assert FleetTopics().of("odom", "b") == Topics().namespaced("b").odom
    for bad in ("", "a b", "a/b", "{name}", "1st"):
        with pytest.raises(C3DInputError, match="vessel name"):
            Topics().namespaced(bad)


def test_a_fleets_frontseat_takes_a_log_folder_not_one_file(tmp_path, capsys):
    example = Path(__file__).parents[1] / "docs" / "examples" / "fleets" / "crossing.toml"
    code = main(["ros", "frontseat", str(example), "--log", str(tmp_path / "run.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--log" in err[0] and "folder" in err[0]
    assert not (tmp_path / "run.npz").exists()


def test_a_fleet_file_given_where_a_scenario_is_expected_says_so(tmp_path, capsys):
    example = Path(__file__).parents[1] / "docs" / "examples" / "fleets" / "crossing.toml"
    assert main(["run", str(example), "--controller", "pid", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a fleet file" in err[0] and "c3d fleet" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_fleet_of_plants_of_your_own_counts_each_as_a_point_unless_it_states_its_length(monkeypatch):
    """Two boats of docs/examples/own_boat.py (no simulator parameters): the clearance is the
    closest distance itself (each a point; it was the WAM-V 16's 4.9 m taken off silently), and
    once the class states waterline_length the half lengths come off it; a length that is not
    one is refused in one line."""
    import importlib

    from c3d_asv.fleet.run import run_fleet
    from c3d_asv.fleet.scenario import fleet_from_dict

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "docs" / "examples"))
    own_boat = importlib.import_module("own_boat")

    vessel = {"plant": "own_boat:OwnBoat", "plant_kwargs": {"damaged": False}}
    fleet = fleet_from_dict({"name": "own", "duration_s": 8.0, "vessels": [
        {"name": "a", "vessel": vessel, "goal": {"x_m": 20.0, "y_m": 0.0}},
        {"name": "b", "vessel": vessel, "initial": {"x_m": 20.0, "y_m": 4.0, "heading_deg": 180.0},
         "goal": {"x_m": 0.0, "y_m": 4.0, "heading_deg": 180.0}}]})
    assert all(v.params is None for v in fleet.vessels)

    def run():
        plants = fleet.make_plants(seed=0)
        return run_fleet(fleet, controllers=[make_controller("pid", plant=p) for p in plants], plants=plants).metrics

    m = run()
    assert m["min_clearance_m"] == pytest.approx(m["min_separation_m"])
    monkeypatch.setattr(own_boat.OwnBoat, "waterline_length", 5.0, raising=False)
    m = run()
    assert m["min_clearance_m"] == pytest.approx(m["min_separation_m"] - 5.0)
    monkeypatch.setattr(own_boat.OwnBoat, "waterline_length", "long", raising=False)
    with pytest.raises(ScenarioError, match="own_boat:OwnBoat.waterline_length must be a length in"):
        run()
