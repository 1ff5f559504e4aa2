"""A run that cannot be made says so in one line and loses nothing that was there.

A vessel whose mass and damping the physics step cannot integrate makes the simulation
diverge: the run stops with :class:`SimulationDivergedError` (one line, exit 2) instead of
writing metrics that are not finite, and an earlier run in the same folder stays as it was.
"""

from __future__ import annotations

import hashlib

import pytest

from c3d_asv.cli import main
from c3d_asv.errors import SimulationDivergedError
from c3d_asv.control import make_controller
from c3d_asv.experiments.run import run_scenario
from c3d_asv.experiments.scenario import load_scenario

#: 0.5 kg with 10^7 N s/m of damping: each 0.01 s physics step overshoots the decay many times over
STIFF = """
name = "stiff"
duration_s = 20.0
[goal]
x_m = 12.0
y_m = 9.0
heading_deg = 60.0
[vessel]
overrides = { mass = 0.5, izz = 0.1, xg = 0.0, x_u = 1e7, y_v = 1e7, n_r = 1e7 }
"""


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_a_diverging_simulation_is_one_line_and_the_earlier_run_stays(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "nominal", "--controller", "pid", "--duration", "10", "--out", str(out)]) == 0
    before = _digests(out)
    assert set(before) == {"log.csv", "metrics.json", "trajectory.png"}
    capsys.readouterr()
    stiff = tmp_path / "stiff.toml"
    stiff.write_text(STIFF)
    for controller in ("pid", "c3d-nominal"):   # the run itself; the nominal model's random walk
        assert main(["run", str(stiff), "--controller", controller, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not finite" in err[0] and "physics_dt_s" in err[0], err
        assert _digests(out) == before                 # nothing of the failed run, no staging left


def test_the_run_loop_stops_at_the_first_state_that_is_not_finite(tmp_path):
    scenario = load_scenario(_write(tmp_path, STIFF))
    plant = scenario.make_plant()
    with pytest.raises(SimulationDivergedError, match=r"t = 0\.\d+ s"):
        run_scenario(scenario, make_controller("pid", plant=plant), seed=0, plant=plant)


def _write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path
