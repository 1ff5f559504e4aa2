"""``c3d run`` and ``c3d reproduce --quick`` with the project's own controllers, on the simulator.

The quick study here is cut to two tests (one unchanged, one with a change during the run) to
keep the suite fast; the CI entry runs the whole quick study the same way.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from c3d_asv.cli import main
from c3d_asv.experiments.report import SCHEMA, STATISTICS

CONTROLLERS = ("pid", "c3d-nominal", "c3d", "oracle")


def _png(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick")
    code = main(["reproduce", "--quick", "--tests", "nominal,motor", "--jobs", "1", "--no-progress",
                 "--out", str(out)])
    return out, code


def test_run_command_writes_metrics_log_and_figure(tmp_path, capsys):
    assert main(["run", "motor", "--controller", "pid", "--seed", "3", "--duration", "40",
                 "--out", str(tmp_path)]) == 0
    shown = json.loads(capsys.readouterr().out)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["seed"] == 3 and metrics["controller"] == "pid" and metrics["scenario"] == "motor"
    assert metrics["duration_s"] == 40.0 and metrics["change_times_s"] == [2.0]
    assert shown["mean_distance_error_m"] == metrics["mean_distance_error_m"]
    header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "x", "y", "psi"] and "a_port" in header
    assert len((tmp_path / "log.csv").read_text().splitlines()) == 402  # header + 0..40 s at 10 Hz
    assert _png(tmp_path / "trajectory.png")[0] > 200


def test_run_command_rejects_an_unknown_controller_in_one_line(tmp_path, capsys):
    assert main(["run", "motor", "--controller", "lqg", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lqg" in err[0] and "c3d-nominal" in err[0]


@pytest.mark.parametrize("value", ["-0.1", "inf", "soon"])
def test_run_command_rejects_a_bad_velocity_lowpass_in_one_line(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as exc:
        main(["run", "motor", "--controller", "c3d", "--velocity-lowpass", value, "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--velocity-lowpass" in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "metrics.json").exists()


def test_reproduce_rejects_tuning_seeds_and_a_lonely_scheduler(tmp_path, capsys):
    assert main(["reproduce", "--seeds", "1001", "--out", str(tmp_path)]) == 2
    assert "below 1000" in capsys.readouterr().err
    assert main(["reproduce", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path)]) == 2
    assert "--executor dask" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_quick_study_json_schema(quick):
    out, code = quick
    assert code == 0
    res = json.loads((out / "results.json").read_text())
    assert res["schema"] == SCHEMA and res["seeds"] == [0] and res["config"]["quick"] is True
    assert res["config"]["duration_s"] == 80.0
    assert {(r["test"], r["controller"]) for r in res["runs"]} == {
        (t, c) for t in ("nominal", "motor") for c in CONTROLLERS}
    for r in res["runs"]:
        assert r["duration_s"] == 80.0 and r["seed"] == 0 and r["invalid_commands"] == 0
    for t in ("nominal", "motor"):
        for c in CONTROLLERS:
            entry = res["summary"][t][c]
            for stat in STATISTICS:
                assert set(entry[stat]) == {"mean", "sem", "n"}
                assert entry[stat]["sem"] is None  # one seed: no standard error
            assert entry["runs"] == 1
    # the oracle, a cascade on the true model, holds station within 2 m on the unchanged test
    assert res["summary"]["nominal"]["oracle"]["mean_distance_error_m"]["mean"] < 2.0
    # the motor change happens during the run: c3d's detector sees it (a delay, or a listed miss)
    motor = res["summary"]["motor"]["c3d"]
    assert motor["detection_delay_s"]["n"] == 1 or motor["missed_detections"] == 1
    # the matched-filter reference: for every controller's run with the change, none without
    for c in CONTROLLERS:
        assert res["summary"]["motor"][c]["matched_filter_delay_s"]["n"] == 1
        assert 0.0 < res["summary"]["motor"][c]["matched_filter_delay_s"]["mean"] < 20.0
        assert res["summary"]["nominal"][c]["matched_filter_delay_s"]["n"] == 0
    assert res["timing"]["computed"] == 8 and res["timing"]["reused"] == 0


def test_quick_study_figures_are_non_empty_pngs(quick):
    out, _ = quick
    res = json.loads((out / "results.json").read_text())
    names = {p.split("/")[-1] for p in res["figures"]}
    assert {"errors_simulation.png", "trajectories_motor.png", "detector_motor.png", "excitation.png",
            "step_response.png"} <= names, res["figure_problems"]
    for rel in res["figures"]:
        w, h = _png(out / rel)
        assert w > 300 and h > 200 and (out / rel).stat().st_size > 10_000


def test_quick_study_report_tables_are_filled(quick):
    out, _ = quick
    text = (out / "report.md").read_text()
    res = json.loads((out / "results.json").read_text())
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 9 and cells[0] in ("nominal", "motor"):
            rows[(cells[0], cells[1])] = cells
    assert set(rows) == {(t, c) for t in ("nominal", "motor") for c in CONTROLLERS}
    problems = {(p["test"], p["controller"]) for p in res["problems"]}
    for (t, c), cells in rows.items():
        scored = res["summary"][t][c]["scored"]
        assert cells[-1] == f"{scored} / 1"
        if scored:
            float(cells[2]), float(cells[4])  # numbers in the error columns
        else:
            assert cells[2] == "n/a" and (t, c) in problems  # and the report says why
    goal_rows = [ln for ln in text.split("## Goals")[1].split("##")[0].splitlines() if ln.startswith("| `")
                 or ln.startswith("| no false") or ln.startswith("| whole")]
    assert len(goal_rows) == len(res["goals"]) >= 10
    assert all(("**pass**" in ln) or ("**FAIL**" in ln) or ("| n/a |" in ln) for ln in goal_rows)
    assert "| detection delay, motor | 3.6 s |" in text
    # the late-run table: last-window errors, VRX score and command effort, as in results.json
    late = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and cells[0] in ("nominal", "motor"):
            late[(cells[0], cells[1])] = cells
    assert set(late) == set(rows)
    for (t, c), cells in late.items():
        e = res["summary"][t][c]
        for col, key in ((2, "final_mean_distance_error_m"), (3, "final_mean_heading_error_deg"),
                         (5, "command_step_mean")):
            value = e[key]["mean"]
            if value is None:
                assert cells[col] == "n/a"
            else:
                assert float(cells[col].split()[0]) == pytest.approx(value, abs=0.006)


def test_a_scenario_file_goes_into_the_study_as_another_test(tmp_path):
    """``--tests`` takes scenario files beside the built-in names; a test outside the paper's
    groups is scored and reported under "Other tests"."""
    own = tmp_path / "harbour.toml"
    own.write_text('name = "harbour"\nduration_s = 80.0\n[goal]\nx_m = -6.0\ny_m = 8.0\nheading_deg = 150.0\n'
                   '[environment.wind]\nspeed_mps = 1.5\ndirection_deg = 30.0\n')
    out = tmp_path / "study"
    assert main(["reproduce", "--quick", "--tests", f"{own},nominal", "--controllers", "pid,c3d-nominal",
                 "--jobs", "1", "--no-progress", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert set(res["summary"]) == {"harbour", "nominal"}
    harbour = [r for r in res["runs"] if r["scenario"] == "harbour"]
    assert {r["controller"] for r in harbour} == {"pid", "c3d-nominal"}
    assert all(r["reached_at_s"] is not None and r["duration_s"] == 80.0 for r in harbour)
    report = (out / "report.md").read_text()
    other = report.split("## Other tests")[1].split("## Figures")[0]
    assert "| harbour | pid |" in other and "| harbour | c3d-nominal |" in other


def test_tune_command_tunes_a_part_for_the_files_vessel(tmp_path, capsys):
    """``c3d tune FILE --part pid`` searches on random tuning problems with the file's vessel and
    writes a [controller.pid] table that the scenario file then takes; the result is no worse
    than the start, and what it scores is the file's vessel, not the WAM-V."""
    import tomllib

    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.experiments.tune import GRIDS

    example = Path(__file__).resolve().parents[1] / "docs" / "examples" / "small_catamaran.toml"
    out = tmp_path / "pid.toml"
    assert main(["tune", str(example), "--part", "pid", "--seeds", "2", "--passes", "1",
                 "--fields", "surge_max,kp_h", "--holdout", "2", "--out", str(out), "--quiet"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["problems"] == 2 and shown["objective"] <= shown["start_objective"]
    # scored again on two problems it did not search on
    assert shown["holdout_start_objective"] > 0 and shown["holdout_objective"] > 0
    assert f"# held out: {shown['holdout_start_objective']:.4f} -> {shown['holdout_objective']:.4f}" in out.read_text()
    table = tomllib.loads(out.read_text())["controller"]["pid"]
    assert set(table) == set(shown["changed"]) and all(table[k] in GRIDS["pid"][k] for k in table)
    tuned = tmp_path / "tuned.toml"
    tuned.write_text(example.read_text() + "\n" + out.read_text())
    assert load_scenario(tuned).controller_settings().pid.surge_max == table.get("surge_max", 0.4)
    # the same search on the WAM-V scores other numbers
    assert main(["tune", "nominal", "--part", "pid", "--seeds", "2", "--passes", "1", "--fields", "surge_max",
                 "--holdout", "0", "--quiet"]) == 0
    wamv = json.loads(capsys.readouterr().out)
    assert wamv["start_objective"] != shown["start_objective"] and wamv["holdout_objective"] is None


def test_tune_command_tunes_a_plant_of_your_own_on_the_plant(tmp_path, capsys, monkeypatch):
    """``c3d tune`` on docs/examples/own_boat.toml (a plant known only through the Plant
    contract): C3D nominal is learnt from the plant once and every problem runs on the plant
    itself, so the start objective is that of C3D nominal learnt from the plant, run on it; the
    changed problems and the oracle's part are refused in one line."""
    from c3d_asv.control.cascade import CascadeController
    from c3d_asv.control.supervisor import plant_nominal_model
    from c3d_asv.control.tuning import evaluate_case, objective, tuning_case
    from c3d_asv.experiments.scenario import load_scenario

    examples = Path(__file__).resolve().parents[1] / "docs" / "examples"
    monkeypatch.syspath_prepend(str(examples))
    monkeypatch.setenv("C3D_CACHE_DIR", str(tmp_path / "cache"))
    boat = str(examples / "own_boat.toml")
    assert main(["tune", boat, "--part", "outer", "--seeds", "1", "--passes", "1", "--fields", "k_x",
                 "--holdout", "0", "--quiet"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["objective"] <= shown["start_objective"]
    scenario = load_scenario(boat)
    model, _, _ = plant_nominal_model(plant=scenario.make_plant(changes=False), cache_dir=tmp_path / "cache")
    settings = scenario.controller_settings()
    direct = evaluate_case(lambda sim: CascadeController(model=model.to_fast(), outer=settings.outer,
                                                         lqr=settings.lqr, cascade=settings.cascade),
                           tuning_case(1000), plant_factory=lambda case: scenario.make_plant(changes=False))
    assert shown["start_objective"] == pytest.approx(objective(direct), abs=1e-9)
    for extra, says in ((["--part", "outer", "--changed", "1"], "cannot be changed"),
                        (["--part", "oracle_lqr"], "no oracle to tune")):
        assert main(["tune", boat, "--seeds", "1", "--quiet", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], err


def test_tune_command_refuses_an_unknown_field_in_one_line(capsys):
    assert main(["tune", "nominal", "--part", "outer", "--fields", "k_x,warp", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warp" in err[0] and "k_x" in err[0]


@pytest.mark.parametrize("option, count, says", [("--seeds", "501", "--seeds: at most 500"),
                                                 ("--changed", "401", "--changed: at most 400"),
                                                 ("--launch", "301", "--launch: at most 300"),
                                                 ("--holdout", "501", "--holdout: at most 500")])
def test_tune_refuses_searched_seeds_that_would_reach_the_held_out_ones(option, count, says, capsys):
    assert main(["tune", "nominal", "--part", "outer", option, count, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_reproduce_runs_a_users_own_controller_beside_the_projects(tmp_path, capsys):
    """--add-controller NAME=MODULE:FUNCTION: the user's factory makes NAME, the project's the
    others, on the same tests and seeds; results, summary and report carry it."""
    code = main(["reproduce", "--quick", "--tests", "nominal", "--controllers", "pid", "--add-controller",
                 "mine=study_support:own_factory", "--jobs", "1", "--no-progress", "--out", str(tmp_path)])
    assert code == 0
    results = json.loads((tmp_path / "results.json").read_text())
    by = {r["controller"]: r for r in results["runs"]}
    assert set(by) == {"pid", "mine"} and by["mine"]["seed"] == by["pid"]["seed"] == 0
    assert by["mine"]["mean_distance_error_m"] != by["pid"]["mean_distance_error_m"]
    assert "mine" in results["summary"]["nominal"]
    assert "| nominal | mine |" in (tmp_path / "report.md").read_text()
    capsys.readouterr()
    assert main(["reproduce", "--quick", "--tests", "nominal", "--add-controller", "mine=no_such_module:f",
                 "--jobs", "1", "--no-progress", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_module" in err[0]
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--add-controller", "mine", "--out", str(tmp_path / "bad2")])
    assert exc.value.code == 2


def test_run_command_takes_a_users_own_controller(tmp_path, capsys):
    assert main(["run", "nominal", "--controller", "study_support:own_factory", "--duration", "30",
                 "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["controller"] == "own_factory" and metrics["reached_at_s"] is not None
    capsys.readouterr()
    assert main(["run", "nominal", "--controller", "no_such_module:f", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_module" in err[0]
    # the options of the built-in controllers do not silently vanish with one's own
    assert main(["run", "nominal", "--controller", "study_support:own_factory", "--velocity-lowpass", "0.14",
                 "--out", str(tmp_path / "lowpass")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--velocity-lowpass" in err[0]
    assert not (tmp_path / "lowpass").exists()


def _error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("c3d: error: ") and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("spec, says", [
    (":", "expected package.module:function"),
    ("study_support:", "expected package.module:function"),
    ("study_support:nothere", "no 'nothere' in its module"),
    ("study_support:NOT_A_FACTORY", "NOT_A_FACTORY is an int, not a function"),
    ("study_support:raising_factory", "raising_factory raised RuntimeError: factory failed on purpose"),
    ("study_support:none_factory", "none_factory returned None, not a controller"),
    ("study_support:lacking_factory", "lacking_factory returned a _NoCommand without command(obs)"),
])
def test_run_command_checks_a_users_controller_before_the_run(spec, says, tmp_path, capsys):
    """``--controller MODULE:FUNCTION``: the form, a callable, a factory that does not raise and a
    result with the Controller contract, each in one line naming --controller; nothing written."""
    assert main(["run", "nominal", "--controller", spec, "--duration", "5", "--out", str(tmp_path / "o")]) == 2
    line = _error_line(capsys)
    assert f"--controller {spec}" in line and says in line, line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, says", [
    (["--controllers", "pid,bogus"], "--controllers: unknown 'bogus'; known: pid, c3d-nominal, c3d, oracle"),
    (["--add-controller", "mine=study_support:nothere"], "--add-controller mine=study_support:nothere: cannot import"),
    (["--add-controller", "mine=study_support:NOT_A_FACTORY"], "not a function"),
    (["--add-controller", "mine=study_support:raising_factory"], "raising_factory raised RuntimeError"),
    (["--add-controller", "mine=study_support:lacking_factory"], "without command(obs)"),
    (["--add-controller", "pid=study_support:own_factory"], "'pid' is a built-in controller"),
])
def test_reproduce_refuses_a_controller_it_could_only_fail_on_before_any_run(argv, says, tmp_path, capsys):
    """Before this check the study ran, each run of the controller failed and the command said
    "1 failed" (the reason only in error.json); a user's ``pid=...`` silently replaced the PID.
    Now: one line, exit code 2, the earlier results untouched and no run started."""
    out = tmp_path / "study"
    out.mkdir()
    (out / "results.json").write_text('{"earlier": true}')
    assert main(["reproduce", "--quick", "--tests", "nominal", "--jobs", "1", "--no-progress", *argv,
                 "--out", str(out)]) == 2
    line = _error_line(capsys)
    assert says in line, line
    assert (out / "results.json").read_text() == '{"earlier": true}' and not (out / "runs").exists()


@pytest.mark.parametrize("name", ["a/b", "../up", ".hidden", "x y"])
def test_reproduce_refuses_an_added_name_unfit_for_a_folder(name, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--add-controller", f"{name}=study_support:own_factory", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "argument --add-controller:" in err[0] and repr(name) in err[0]
    assert not (tmp_path / "o").exists()
