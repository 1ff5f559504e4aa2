"""The study machinery: planning, resuming, summaries, goals, report and figures.

Runs close the loop on the real simulator with test-only stand-in controllers
(``study_support``), so these tests check the plumbing, not the project's controllers.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest

from c3d_asv.errors import C3DInputError
from c3d_asv.experiments.executors import SerialExecutor, make_executor
from c3d_asv.experiments.report import STATISTICS, mean_sem, run_problems
from c3d_asv.experiments.study import StudyConfig, plan_runs, run_dir, run_study

import study_support

TESTS = ("nominal", "motor_rudder_load", "real_nominal", "real_motor")


def _config(**kw) -> StudyConfig:
    base = dict(tests=TESTS, seeds=(0, 1), duration_s=40.0, controller_factory=study_support.FACTORY, quick=True)
    base.update(kw)
    return StudyConfig(**base)


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    outcome = run_study(_config(), out_dir=out, executor=SerialExecutor(), progress=False)
    return out, outcome


def test_mean_sem_matches_hand_computed_values():
    s = mean_sem([1.0, 2.0, 6.0, None, float("nan")])
    assert s["n"] == 3 and s["mean"] == pytest.approx(3.0)
    assert s["sem"] == pytest.approx(math.sqrt(7.0) / math.sqrt(3.0))  # std(ddof=1) = sqrt(7)
    assert mean_sem([4.0]) == {"mean": 4.0, "sem": None, "n": 1}
    assert mean_sem([]) == {"mean": None, "sem": None, "n": 0}


def test_evaluation_seeds_stay_below_the_tuning_seeds():
    from c3d_asv.control.tuning import FIRST_TUNING_SEED

    from c3d_asv.experiments.study import FIRST_TUNING_SEED as STUDY_FIRST

    assert STUDY_FIRST == FIRST_TUNING_SEED
    assert max(StudyConfig().seeds) < FIRST_TUNING_SEED


def test_plan_covers_every_combination_once_with_distinct_keys():
    cfg = _config(seeds=(0, 1, 2))
    specs = plan_runs(cfg)
    assert len(specs) == len(TESTS) * 4 * 3
    assert len({(s.test, s.controller, s.seed) for s in specs}) == len(specs)
    assert len({s.key for s in specs}) == len(specs)
    assert {s.seed for s in specs if s.artefacts} == {0}
    # the key follows what is run: another duration gives other keys
    other = plan_runs(_config(seeds=(0, 1, 2), duration_s=41.0))
    assert not {s.key for s in specs} & {s.key for s in other}


def test_config_rejects_bad_values():
    with pytest.raises(C3DInputError, match="seeds"):
        _config(seeds=(0, 0))
    with pytest.raises(C3DInputError, match="seeds"):
        _config(seeds=(-1,))
    with pytest.raises(C3DInputError, match="tuned on seeds from 1000"):
        _config(seeds=(0, 1000))
    with pytest.raises(C3DInputError, match="duration_s"):
        _config(duration_s=float("nan"))
    with pytest.raises(C3DInputError, match="controller_factory"):
        _config(controller_factory="no_colon")
    with pytest.raises(C3DInputError, match="scheduler"):
        make_executor("dask")
    with pytest.raises(C3DInputError, match="executor"):
        make_executor("slurm")


def test_results_json_schema_and_summary_values(study):
    out, outcome = study
    assert outcome.computed == len(TESTS) * 4 * 2 and outcome.reused == 0 and not outcome.failures
    res = json.loads((out / "results.json").read_text())
    assert res["schema"] == "c3d-asv/study-results/1"
    assert res["seeds"] == [0, 1] and res["config"]["seeds"] == [0, 1]
    assert len(res["runs"]) == len(TESTS) * 4 * 2
    for r in res["runs"]:
        for k in ("test", "controller", "seed", "mean_distance_error_m", "mean_heading_error_deg",
                  "std_distance_error_m", "std_heading_error_deg", "detection_delay_s", "study_key"):
            assert k in r
    assert set(res["summary"]) == set(TESTS)
    for test in TESTS:
        assert set(res["summary"][test]) == {"pid", "c3d-nominal", "c3d", "oracle"}
        for ctrl, entry in res["summary"][test].items():
            for stat in STATISTICS:
                assert set(entry[stat]) == {"mean", "sem", "n"}
            runs = [r for r in res["runs"] if r["test"] == test and r["controller"] == ctrl]
            vals = [r["mean_distance_error_m"] for r in runs if r["mean_distance_error_m"] is not None]
            assert entry["mean_distance_error_m"]["n"] == len(vals) == 2
            assert entry["mean_distance_error_m"]["mean"] == pytest.approx(sum(vals) / 2)
            assert entry["mean_distance_error_m"]["sem"] == pytest.approx(abs(vals[0] - vals[1]) / 2)
            assert entry["seeds"] == [0, 1]
    # the fixture "detects" 0.7 s after each change during the run, once per change time
    delay = res["summary"]["motor_rudder_load"]["c3d"]["detection_delay_s"]
    assert delay["mean"] == pytest.approx(study_support.FIXTURE_DELAY_S, abs=0.11) and delay["n"] == 2
    assert res["summary"]["nominal"]["c3d"]["detection_delay_s"]["n"] == 0
    assert res["summary"]["nominal"]["c3d"]["false_alarms"] == 0
    assert res["summary"]["real_motor"]["c3d"]["missed_detections"] == 0
    assert res["summary"]["real_motor"]["pid"]["missed_detections"] is None


def test_goal_rows_are_measured_and_judged(study):
    out, _ = study
    res = json.loads((out / "results.json").read_text())
    goals = {g["goal"]: g for g in res["goals"]}
    delay = next(g for k, g in goals.items() if "detection delay <= 1.5 s" in k)
    assert delay["pass"] is True and "motor_rudder_load 0.70 s" in delay["measured"]
    alarms = next(g for k, g in goals.items() if "no false alarm" in k)
    assert alarms["pass"] is True and "0 false alarm(s) in 4 runs" == alarms["measured"]
    wall = next(g for k, g in goals.items() if "whole default study" in k)
    assert wall["pass"] is None  # a quick, reduced study cannot judge the default study's time
    dist = next(g for k, g in goals.items() if "mean distance error < 1 m" in k)
    worst = max(res["summary"][t]["c3d"]["mean_distance_error_m"]["mean"] for t in ("nominal", "motor_rudder_load"))
    assert dist["pass"] is (worst < 1.0) and f"{worst:.2f} m" in dist["measured"]
    imp = next(g for k, g in goals.items() if "below `pid`" in k)
    a = res["summary"]["motor_rudder_load"]["c3d"]["mean_distance_error_m"]["mean"]
    b = res["summary"]["motor_rudder_load"]["pid"]["mean_distance_error_m"]["mean"]
    assert imp["pass"] is ((1 - a / b) >= 0.4)
    o = res["summary"]["motor_rudder_load"]["oracle"]["mean_distance_error_m"]["mean"]
    assert imp["note"] == f"for reference, `oracle` (true model): motor_rudder_load {100 * (1 - o / b):.0f} % below"
    paper = {r["claim"]: r for r in res["paper"]}
    assert paper["detection delay, real_motor"]["paper"] == "6.6 s"
    assert paper["detection delay, real_motor"]["holds"] is True
    assert paper["detection delay, motor"]["ours"] == "n/a"  # not in this study


def test_report_tables_filled_and_figures_non_empty(study):
    out, outcome = study
    text = (out / "report.md").read_text()
    for heading in ("## Goals", "## Our numbers beside the paper's", "## Simulated tests",
                    "## Lake tests (re-created in simulation)", "## Runs where something went wrong"):
        assert heading in text
    for test in TESTS:
        for ctrl in ("pid", "c3d-nominal", "c3d", "oracle"):
            rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in text.splitlines()
                    if ln.startswith(f"| {test} | {ctrl} |")]
            rows = [r for r in rows if len(r) == 9]  # the summary table (not the problem list)
            assert len(rows) == 1
            assert "±" in rows[0][2] and "±" in rows[0][4] and rows[0][-1] == "2 / 2"
    assert "< 1.9 m" in text and "< 12.8 deg" in text and ">= 13.9 %" in text and "6.6 s" in text
    names = {p.name for p in outcome.figures}
    assert {"errors_simulation.png", "errors_lake.png", "trajectories_motor_rudder_load.png",
            "trajectories_real_motor.png"} <= names
    for p in outcome.figures:
        w, h = _png_size(p)
        assert w > 200 and h > 200 and p.stat().st_size > 5000
        assert f"({p.relative_to(out).as_posix()})" in text
    # the artefact seed's runs carry their log and trajectory; other seeds only metrics
    d0 = run_dir(out, test="motor_rudder_load", controller="c3d", seed=0)
    d1 = run_dir(out, test="motor_rudder_load", controller="c3d", seed=1)
    assert (d0 / "log.csv").stat().st_size > 1000 and _png_size(d0 / "trajectory.png")[0] > 200
    assert sorted(p.name for p in d1.iterdir()) == ["metrics.json"]


def test_rerun_reuses_everything_and_changed_settings_recompute(study, tmp_path):
    out, _ = study
    before = {p: p.stat().st_mtime_ns for p in out.glob("runs/**/metrics.json")}
    again = run_study(_config(), out_dir=out, executor=SerialExecutor(), progress=False, report=False)
    assert again.computed == 0 and again.reused == len(before)
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/**/metrics.json")} == before
    # a different run length is another study: nothing is reused
    small = _config(tests=("nominal",), controllers=("pid",), seeds=(0,))
    run_study(small, out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    other = run_study(_config(tests=("nominal",), controllers=("pid",), seeds=(0,), duration_s=30.0),
                      out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    assert other.computed == 1 and other.reused == 0
    assert json.loads((run_dir(tmp_path, test="nominal", controller="pid", seed=0) / "metrics.json")
                      .read_text())["duration_s"] == 30.0


def test_a_run_stored_by_other_code_is_recomputed(tmp_path, monkeypatch):
    import c3d_asv.experiments.study as study_mod

    small = _config(tests=("nominal",), controllers=("pid",), seeds=(0,))
    first = run_study(small, out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    assert first.computed == 1
    monkeypatch.setattr(study_mod, "_code_digest", lambda: "another-version-of-the-code")
    again = run_study(small, out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    assert again.computed == 1 and again.reused == 0


def test_a_failing_run_is_reported_retried_and_does_not_stop_the_others(tmp_path):
    cfg = _config(tests=("motor",), controllers=("pid", "boom"), seeds=(0,), duration_s=20.0)
    outcome = run_study(cfg, out_dir=tmp_path, executor=SerialExecutor(), progress=False)
    assert [f["controller"] for f in outcome.failures] == ["boom"]
    assert "failed on purpose" in outcome.failures[0]["error"]
    assert len(outcome.runs) == 1 and outcome.runs[0]["controller"] == "pid"
    boom = run_dir(tmp_path, test="motor", controller="boom", seed=0)
    assert not (boom / "metrics.json").exists()
    assert "failed on purpose" in json.loads((boom / "error.json").read_text())["error"]
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["summary"]["motor"]["boom"]["runs"] == 0
    assert any(p["controller"] == "boom" and p["problem"].startswith("raised:") for p in res["problems"])
    assert "| motor | boom | 0 | raised:" in (tmp_path / "report.md").read_text()
    again = run_study(cfg, out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    assert again.reused == 1 and again.computed == 0 and len(again.failures) == 1  # retried, failed again


def test_problem_list_names_each_kind_of_trouble():
    runs = [
        {"test": "a", "controller": "c3d", "seed": 0, "reason": "never within 2 m of the goal (closest 3.00 m)",
         "change_times_s": [2.0], "duration_s": 100.0, "detection_delay_s": None, "false_alarms": 1,
         "detection_times_s": [50.0], "retrains": [{"accepted": False, "reason": "worse fit"}],
         "events": [{"t": 1.0, "kind": "failsafe"}, {"t": 2.0, "kind": "riccati_failed"},
                    {"t": 9.9, "kind": "slow_velocity_sensor"},
                    {"t": 60.0, "kind": "probation_failed", "detail": {"old_error": 0.25, "new_error": 0.45}}],
         "invalid_commands": 3},
        {"test": "a", "controller": "pid", "seed": 0, "reason": None, "change_times_s": [2.0],
         "duration_s": 100.0, "detection_delay_s": None, "false_alarms": 0, "retrains": [], "events": []},
        {"test": "b", "controller": "c3d", "seed": 1, "reason": None, "change_times_s": [2.0],
         "duration_s": 100.0, "detection_delay_s": 1.0, "false_alarms": 0, "retrains": [],
         "events": [{"t": 60.0, "kind": "probation_failed",
                     "detail": {"old_error": 0.5, "new_error": 0.6, "made_m": 3.25, "asked_m": 9.9, "stalled": True}}]},
    ]
    rows = run_problems(runs, [], detecting=("c3d",))
    stalled = [r["problem"] for r in rows if r["test"] == "b"]
    assert stalled == ["1 new model(s) put back after the probation (the vessel made 3.2 m of the 9.9 m toward "
                       "the goal that the far mode asked)"]
    rows = [r for r in rows if r["test"] == "a"]
    assert {r["kind"] for r in rows} == {"not_scored", "invalid_commands", "false_alarm", "missed_detection",
                                         "retrain_rejected", "failsafe", "riccati_failed",
                                         "slow_velocity_sensor", "model_put_back"}
    probs = [p["problem"] for p in rows]
    assert any("never within 2 m" in p for p in probs)
    assert any("3 invalid" in p for p in probs)
    assert any("1 false alarm(s) (detections at 50.0 s)" in p for p in probs)
    assert any("change at 2.0 s not detected" in p for p in probs)
    assert any("retrain(s) rejected (worse fit)" in p for p in probs)
    assert any("failsafe" in p for p in probs) and any("riccati_failed" in p for p in probs)
    assert any("slow_velocity_sensor" in p for p in probs)
    assert any("1 new model(s) put back after the probation (its prediction error 1.8x" in p for p in probs)
    assert len(probs) == 9  # nothing listed for the pid run (it has no detector)


def test_paper_improvement_claim_is_judged_on_the_papers_tests_only():
    """Scenario files given with ``--tests`` are not the paper's tests: its "13.9 % below the
    methods that ignore changes" row is computed over the changed tests of its own groups."""
    from c3d_asv.experiments.report import compare_with_paper

    def cell(value):
        return {"mean_distance_error_m": {"mean": value, "sem": 0.0},
                "mean_heading_error_deg": {"mean": 1.0, "sem": 0.0},
                "detection_delay_s": {"mean": None, "sem": None}}

    summary = {"motor": {"c3d": cell(0.5), "pid": cell(1.0), "c3d-nominal": cell(0.8)},
               "my_boat": {"c3d": cell(2.0), "pid": cell(1.0), "c3d-nominal": cell(1.0)}}
    groups = [{"key": "simulation", "tests": ["nominal", "motor"]}, {"key": "lake", "tests": ["real_motor"]}]
    results = {"summary": summary, "config": {"groups": groups}, "tests": {}}
    rows = {r["claim"]: r for r in compare_with_paper(results, changed_tests=["motor", "my_boat"])}
    claim = next(r for k, r in rows.items() if "ignore changes" in k)
    assert claim["ours"] == "min 37.5 %" and claim["holds"] is True    # motor only: 1 - 0.5 / 0.8
    only_custom = {"summary": {"my_boat": summary["my_boat"]}, "config": {"groups": groups}, "tests": {}}
    rows = {r["claim"]: r for r in compare_with_paper(only_custom, changed_tests=["my_boat"])}
    assert next(r for k, r in rows.items() if "ignore changes" in k)["ours"] == "n/a"


def test_controller_factories_route_each_controller_to_its_factory():
    cfg = StudyConfig(tests=TESTS, controllers=("pid", "mine"), seeds=(0,), controller_factory=study_support.FACTORY,
                      controller_factories=(("mine", "study_support:own_factory"),))
    specs = plan_runs(cfg)
    assert {s.controller: s.factory for s in specs} == {"pid": study_support.FACTORY,
                                                        "mine": "study_support:own_factory"}
    assert len({s.key for s in specs}) == len(specs)
    for bad in ((("other", "study_support:own_factory"),), (("mine", "no-colon"),),
                (("mine", "a:b"), ("mine", "a:c"))):
        with pytest.raises(C3DInputError, match="controller_factories"):
            StudyConfig(tests=TESTS, controllers=("pid", "mine"), seeds=(0,), controller_factories=bad)


def test_a_factory_modules_unavailable_hook_is_heard_and_its_failure_is_one_line(tmp_path, monkeypatch):
    """An added controller's module may say which tests its controller cannot run
    (``unavailable``): those pairs are listed as not run with its reason; a hook that raises
    stops the study in one line naming it, before any run."""
    from dataclasses import replace

    (tmp_path / "hook_mod.py").write_text(
        "from c3d_asv.control.pid import PIDController\n"
        "def make(name, *, scenario, plant, seed, quick):\n"
        "    return PIDController()\n"
        "def unavailable(name, *, scenario):\n"
        "    if scenario.name == 'motor':\n"
        "        return 'needs both motors'\n"
        "    if scenario.name == 'motor_rudder':\n"
        "        raise RuntimeError('cannot tell')\n"
        "    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    config = StudyConfig(tests=("nominal", "motor"), controllers=("mine",), controller_factories=(("mine", "hook_mod:make"),),
                         seeds=(0,), duration_s=5.0, artefact_seeds=(), quick=True)
    out = run_study(config, out_dir=tmp_path / "a", progress=False, report=False)
    assert [(r["test"], r["controller"]) for r in out.runs] == [("nominal", "mine")] and out.failures == []
    assert out.not_run == [{"test": "motor", "controller": "mine", "seeds": [0], "reason": "needs both motors"}]
    config = replace(config, tests=("nominal", "motor_rudder"))
    with pytest.raises(C3DInputError) as exc:
        run_study(config, out_dir=tmp_path / "b", progress=False, report=False)
    assert str(exc.value) == "study: hook_mod.unavailable('mine', scenario='motor_rudder') raised RuntimeError: cannot tell"
    assert not (tmp_path / "b" / "runs").exists()
