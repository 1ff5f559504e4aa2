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
from c3d_asv.errors import ScenarioError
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


BLACK_BOX = '''
from c3d_asv.experiments.scenario import scenario_from_dict


class BlackBox:
    """The small catamaran known only through the Plant contract: no base_params, no delay
    stated; with damaged=True its starboard motor loses 30 % at 40 s of its own clock."""

    def __init__(self, *, source, damaged=True):
        import tomllib
        data = tomllib.loads(open(source).read())
        if not damaged:
            data.pop("changes")
        self._sim = scenario_from_dict(data, source=source).make_plant()
        self.control_dt = self._sim.control_dt
        self.change_times_s = [40.0] if damaged else []

    def reset(self, *, seed=None, initial_pose=(0.0, 0.0, 0.0)):
        return self._sim.reset(seed=seed, initial_pose=initial_pose)

    def step(self, command):
        return self._sim.step(command)

    @property
    def truth(self):
        return self._sim.truth

    @property
    def time(self):
        return self._sim.time
'''


def test_a_plant_known_only_through_the_contract_is_learnt_from_itself(tmp_path, monkeypatch):
    """The same catamaran as a plant of the user's own, which states neither its parameters nor
    its delay: the nominal model is learnt from the plant's own random walk (before, the WAM-V's
    was used: 5.1 m and 97 deg on this boat), the delay identified from its step response, the
    detector calibrated on its own runs (the nominal vessel built from nominal_plant_kwargs),
    and its own change_times_s reach the metrics."""
    from c3d_asv.experiments.study import build_controller

    (tmp_path / "blackbox_boat.py").write_text(BLACK_BOX)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("C3D_CACHE_DIR", str(tmp_path / "cache"))
    data = tomllib.loads(EXAMPLE.read_text())      # its goal and controller tables
    for table in ("changes", "environment", "sensors", "simulation"):   # the plant makes its own
        data.pop(table, None)
    data["name"] = "black_box"
    data["vessel"] = {"plant": "blackbox_boat:BlackBox", "plant_kwargs": {"source": str(EXAMPLE)},
                      "nominal_plant_kwargs": {"damaged": False}}
    scenario = scenario_from_dict(data, source=str(EXAMPLE))
    assert scenario.plant_path == "blackbox_boat:BlackBox" and not scenario.changes
    assert scenario.make_plant(changes=False).change_times_s == []      # the nominal vessel
    plant = scenario.make_plant()
    nominal = build_controller("c3d-nominal", scenario=scenario, plant=plant, seed=3)
    assert nominal.inner.model.input_delay_steps == 2                                # 0.2 s at 10 Hz, identified
    m = run_scenario(scenario, nominal, seed=3, plant=plant).metrics
    assert m["reached_at_s"] is not None and m["mean_distance_error_m"] < 1.5, m["mean_distance_error_m"]
    assert m["mean_heading_error_deg"] < 5.0, m["mean_heading_error_deg"]
    c3d = build_controller("c3d", scenario=scenario, plant=plant, seed=3)
    c = run_scenario(scenario, c3d, seed=3, plant=plant).metrics
    assert c["change_times_s"] == [40.0]
    assert c["detection_times_s"] and 40.0 < c["detection_times_s"][0] < 80.0, c["detection_times_s"]
    assert c["false_alarms"] == 0
    with pytest.raises(ScenarioError, match="oracle needs its true parameters"):
        build_controller("oracle", scenario=scenario, plant=plant, seed=3)


def test_c3d_nominal_holds_station_on_a_boat_whose_model_is_its_own(monkeypatch, tmp_path):
    """docs/examples/own_boat.py: a 430 kg twin-outboard boat written without the project's
    simulator (its own mass, Coriolis, damping, quadratic outboards, delay, lag, wind and
    sensors). Learnt from its own random walk, C3D nominal reaches the goal and holds it within
    1 m and 5 deg over the paper's window, on the boat's own dynamics."""
    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.experiments.study import build_controller

    monkeypatch.syspath_prepend(str(EXAMPLE.parent))
    monkeypatch.setenv("C3D_CACHE_DIR", str(tmp_path / "cache"))
    scenario = load_scenario(EXAMPLE.parent / "own_boat.toml")
    plant = scenario.make_plant()
    ctl = build_controller("c3d-nominal", scenario=scenario, plant=plant, seed=1)
    # its 0.3 s delay identified from its step response, within a period (the fit takes part
    # of the 0.25 s thrust lag for a pole)
    assert abs(ctl.inner.model.input_delay_steps - 3) <= 1
    res = run_scenario(scenario, ctl, seed=1, plant=plant)
    assert np.all(np.isfinite(res.commands)) and np.abs(res.commands).max() <= 1.0
    m = res.metrics
    assert m["reached_at_s"] is not None and m["reached_at_s"] < 60.0, m["reached_at_s"]
    assert m["mean_distance_error_m"] < 1.0, m["mean_distance_error_m"]
    assert m["mean_heading_error_deg"] < 5.0, m["mean_heading_error_deg"]


def test_a_study_lists_the_oracle_on_a_plant_of_your_own_as_not_run(monkeypatch, tmp_path):
    """The oracle needs the plant's true parameters, which docs/examples/own_boat.py does not
    expose: a study with the default controllers lists that pair as not run, with the reason,
    instead of failing every seed (and exiting 1); the other controllers run as usual. A study
    in which no run can be made is refused in one line."""
    import json

    from c3d_asv.errors import C3DInputError
    from c3d_asv.experiments.study import StudyConfig, run_study

    monkeypatch.syspath_prepend(str(EXAMPLE.parent))
    monkeypatch.setenv("C3D_CACHE_DIR", str(tmp_path / "cache"))
    test = str(EXAMPLE.parent / "own_boat.toml")
    config = StudyConfig(tests=(test,), controllers=("pid", "oracle"), seeds=(0, 1), duration_s=20.0,
                         artefact_seeds=(), quick=True)
    out = run_study(config, out_dir=tmp_path / "study", progress=False)
    assert out.failures == []
    assert [(r["controller"], r["seed"]) for r in out.runs] == [("pid", 0), ("pid", 1)]
    assert [(x["test"], x["controller"], x["seeds"]) for x in out.not_run] == [("own_boat", "oracle", [0, 1])]
    assert "does not expose 'base_params'" in out.not_run[0]["reason"]
    results = json.loads(out.results.read_text())
    assert results["timing"]["not_run"] == 2 and results["timing"]["failed"] == 0
    assert results["not_run"] == out.not_run
    assert not any(p["kind"] == "raised" for p in results["problems"])
    report = out.report.read_text()
    assert "## Runs not made" in report and "| own_boat | oracle | 0, 1 |" in report
    with pytest.raises(C3DInputError, match="no run can be made: oracle on own_boat: the plant does not expose"):
        run_study(StudyConfig(tests=(test,), controllers=("oracle",), seeds=(0,), duration_s=20.0, quick=True),
                  out_dir=tmp_path / "oracle_only", progress=False)


def _own_boat_learner(monkeypatch, tmp_path):
    """``(learn, calls)``: ``learn(*, plant_key=None, learning_key)`` runs ``plant_nominal_model``
    (120 s of data, cache folder ``tmp_path/cache``) on the undamaged docs/examples boat with that
    ``learning_key``; ``calls`` lists the length of every data collection it drove."""
    import c3d_asv.koopman as koopman
    from c3d_asv.control.supervisor import NominalTraining, plant_nominal_model
    from c3d_asv.experiments.scenario import load_scenario

    monkeypatch.syspath_prepend(str(EXAMPLE.parent))
    scenario = load_scenario(EXAMPLE.parent / "own_boat.toml")
    calls: list[int] = []
    real = koopman.collect

    def counting(plant, commands, **kw):
        calls.append(len(commands))
        return real(plant, commands, **kw)

    monkeypatch.setattr(koopman, "collect", counting)
    training = NominalTraining(duration_s=120.0)

    def learn(*, plant_key=None, learning_key):
        plant = scenario.make_plant(changes=False)
        plant.learning_key = learning_key
        return plant_nominal_model(plant=plant, training=training, cache_dir=tmp_path / "cache", plant_key=plant_key)

    return learn, calls


def test_a_plant_of_your_own_is_driven_for_its_learning_data_once_per_process(monkeypatch, tmp_path):
    """With a key naming the nominal plant, the second controller built for it reuses the step
    test and random walk recorded for the first (the same model, the plant not driven again);
    another key, or none, drives the plant again."""
    learner, calls = _own_boat_learner(monkeypatch, tmp_path)

    def learn(key):                          # no learning_key: nothing kept on disk, the memo alone
        return learner(plant_key=key, learning_key=None)

    first = learn("boat-a")
    again = learn("boat-a")
    assert calls == [1200]                               # 120 s at 10 Hz, recorded once
    assert again[2] == first[2] and np.array_equal(again[1].nu, first[1].nu)
    assert again[0].input_delay_steps == first[0].input_delay_steps
    learn("boat-b")
    learn(None)
    learn(None)
    assert calls == [1200] * 4


def test_nothing_takes_the_wamv_for_a_plant_of_your_own(monkeypatch):
    """A scenario whose vessel is a plant of the user's own has no simulator parameters
    (Scenario.params is None), so a detection stream, which puts the project's changes on the
    built-in simulator, refuses it in one line instead of running the WAM-V 16 in its place."""
    from c3d_asv.detection.evaluation import excited_stream
    from c3d_asv.errors import C3DInputError
    from c3d_asv.experiments.scenario import load_scenario

    monkeypatch.syspath_prepend(str(EXAMPLE.parent))
    scenario = load_scenario(EXAMPLE.parent / "own_boat.toml")
    assert scenario.params is None and scenario.plant_path == "own_boat:OwnBoat"
    with pytest.raises(C3DInputError, match="a plant of your own") as exc:
        excited_stream(seed=0, duration_s=5.0, scenario=scenario)
    assert "\n" not in str(exc.value)


def test_a_vessel_without_astern_thrust_turns_while_making_way_and_reaches_a_goal_behind_it(tmp_path):
    """The WAM-V 16 hull on motors that give no thrust astern, its goal 18 m behind it: the far
    mode asked for full astern, both thrusters went to -1, which gives nothing, and the vessel
    never moved (closest 18.0 m in 200 s). The cascade reads the astern authority of its model
    (the learnt input map, or the oracle's thrust curve), drives ahead only, and reaches the
    goal; on the WAM-V's own motors (100 N astern) nothing changes."""
    from c3d_asv.control.factory import ControllerSettings
    from c3d_asv.control.supervisor import NominalTraining
    from c3d_asv.vessel import Simulator

    data = {"name": "no_reverse", "duration_s": 150.0, "vessel": {"thrust": {"forward_n": 250.0, "reverse_n": 0.0}},
            "goal": {"x_m": -15.0, "y_m": 10.0, "heading_deg": 200.0},
            "environment": {"wind": {"speed_mps": 3.0, "direction_deg": 40.0}}}
    scenario = scenario_from_dict(data)
    settings = ControllerSettings(nominal=NominalTraining(duration_s=300.0))
    for name in ("oracle", "c3d-nominal"):
        plant = scenario.make_plant()
        ctl = make_controller(name, plant=plant, vessel=scenario.params, settings=settings, cache_dir=tmp_path)
        assert ctl.inner.reverse_ratio < 0.08 and ctl.outer.forward_only, (name, ctl.inner.reverse_ratio)
        res = run_scenario(scenario, ctl, seed=2, plant=plant)
        assert np.all(np.isfinite(res.commands))
        m = res.metrics
        assert m["reached_at_s"] is not None and m["reached_at_s"] < 120.0, (name, m["reached_at_s"])
        assert m["final_mean_distance_error_m"] < 6.0, (name, m["final_mean_distance_error_m"])
    wamv = make_controller("oracle", plant=Simulator())
    assert wamv.inner.reverse_ratio > 0.3 and not wamv.outer.forward_only


def test_a_plant_that_states_a_learning_key_is_driven_for_its_data_once_on_disk(monkeypatch, tmp_path):
    """A plant that wraps a slow simulator or runs in real time may state learning_key: its step
    test's delay and random walk are then kept in the cache folder under that key, and a later
    call (another process, another c3d run) does not drive it again; another key, or a damaged
    entry, records again; a key that is not a short string is one line."""
    import json as _json

    learner, calls = _own_boat_learner(monkeypatch, tmp_path)
    cache = tmp_path / "cache"

    def learn(key):
        return learner(learning_key=key)

    first = learn("own-boat v1")
    again = learn("own-boat v1")
    assert calls == [1200]
    assert again[2] == first[2] and np.array_equal(again[1].nu, first[1].nu)
    assert again[0].input_delay_steps == first[0].input_delay_steps
    learn("own-boat v2")
    assert calls == [1200] * 2
    stored = sorted(cache.glob("plant-data-*.npz"))
    assert len(stored) == 2 and all(_json.loads(p.with_suffix(".json").read_text())["input_delay_s"] > 0
                                    for p in stored)
    for p in stored:
        p.write_bytes(b"not a file")
    learn("own-boat v1")
    assert calls == [1200] * 3
    with pytest.raises(ScenarioError, match="OwnBoat.learning_key must be a non-empty printable string"):
        learn("")
