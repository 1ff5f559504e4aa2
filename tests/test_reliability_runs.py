"""A run, a controller or a model that cannot be made says so in one line and loses nothing.

A vessel whose mass and damping the physics step cannot integrate makes the simulation
diverge: the run stops with :class:`SimulationDivergedError` (one line, exit 2) instead of
writing metrics that are not finite, and an earlier run in the same folder stays as it was. LQR weights the Riccati equation cannot
take are refused on load; a gain that does not exist names the settings table. A linear model
file with numbers that are not finite or out of range is a ModelFileError.
"""

from __future__ import annotations

import hashlib
import re

import numpy as np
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


def test_weights_with_no_stabilising_gain_name_the_settings_table(monkeypatch):
    import c3d_asv.control.lqr as lqr
    from c3d_asv.errors import RiccatiError, ScenarioError
    from c3d_asv.vessel import Simulator

    def no_gain(*args, **kwargs):
        raise RiccatiError("discrete Riccati equation has no stabilising solution: (test)")

    monkeypatch.setattr(lqr, "solve_gain", no_gain)
    with pytest.raises(ScenarioError, match=r"^controller\.oracle_lqr: these weights give oracle no stabilising"):
        make_controller("oracle", plant=Simulator())


@pytest.mark.parametrize("weights, message", [
    ({"q_i": [1e-300, 1e-300]}, "lqr.q_i: must be positive definite, its eigenvalues >= 1e-09"),
    ({"q_i": [1e300, 1e300]}, "lqr.q_i: every entry must lie in [-1e+09, 1e+09]"),
    ({"r": [1e-12, 1.0]}, "lqr.r: must be positive definite"),
])
def test_weights_the_riccati_equation_cannot_take_are_refused_on_load(weights, message):
    from c3d_asv.control.lqr import KoopmanLQRParams
    from c3d_asv.errors import ScenarioError

    with pytest.raises(ScenarioError, match=re.escape(message)):
        KoopmanLQRParams(**weights)


def _linear_model_file(tmp_path, **change):
    """A DMDc model file fitted on the simulator, with some of its arrays replaced."""
    from c3d_asv.excitation import RandomWalk, RandomWalkParams
    from c3d_asv.koopman import DMDc, collect
    from c3d_asv.vessel import Simulator

    cmds = RandomWalk(RandomWalkParams()).generate(n_steps=300, control_dt=0.1, seed=3)
    data = collect(Simulator(), cmds, seed=3)
    good = DMDc().fit(data).save(tmp_path / "good.npz")
    with np.load(good, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    data.save(tmp_path / "data.npz")
    return bad


@pytest.mark.parametrize("name, change, message", [
    ("nan", lambda a: {"A": np.where(np.eye(len(a["A"])) > 0, np.nan, a["A"])}, "A must hold finite numbers"),
    ("scale0", lambda a: {"scale": np.zeros(3)}, "scale must be > 0"),
    ("delay", lambda a: {"input_delay_steps": np.array(10**9)}, "input_delay_steps must be an integer in [0, 50]"),
])
def test_a_linear_model_file_with_bad_numbers_is_refused(name, change, message, tmp_path, capsys):
    from c3d_asv.errors import ModelFileError
    from c3d_asv.koopman.io import load_model

    probe = _linear_model_file(tmp_path)
    with np.load(probe, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    bad = _linear_model_file(tmp_path, **change(arrays))
    with pytest.raises(ModelFileError, match=re.escape(message)):
        load_model(bad)
    assert main(["evaluate", str(bad), str(tmp_path / "data.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and message in err[0]


def test_a_data_file_given_as_a_bag_and_a_plant_that_raises_are_one_line(tmp_path, capsys, monkeypatch):
    from c3d_asv.errors import DataError
    from c3d_asv.ros.bags import read_states

    not_a_bag = tmp_path / "data.bag"
    not_a_bag.write_bytes(b"#ROSBAG V2.0\n\xae\xff" + bytes(range(256)) * 4)   # not text past the magic
    with pytest.raises(DataError, match="not a readable ROS 1 bag"):
        read_states(not_a_bag, odom_topic="/wamv/sensors/position/p3d_wamv")
    err = _run_own_plant(tmp_path, capsys, monkeypatch, module="boom_plant",
                         source="class Boat:\n    def __init__(self, **kw):\n"
                                "        raise RuntimeError('hull not found')\n",
                         vessel='plant = "boom_plant:Boat"\nplant_kwargs = { size = 2 }\n')
    assert err == ["c3d: error: vessel.plant: boom_plant:Boat(size) raised RuntimeError: hull not found"]
    assert not (tmp_path / "out").exists()


OWN_PLANT = ("from c3d_asv.vessel import Simulator\n"
             "class Boat(Simulator):\n"
             "    base_params = property(lambda self: None)\n")


@pytest.mark.parametrize("extra, field", [
    ('preset = "wamv16"\n', "vessel.preset"),
    ("overrides = { mass = 300.0 }\n", "vessel.overrides"),
    ("[vessel.thrust]\nforward_n = 40.0\nreverse_n = 20.0\n", "vessel.thrust"),
    ("[simulation]\ncontrol_dt_s = 0.2\n", "simulation"),
    ("[environment.wind]\nspeed_mps = 3.0\n", "environment"),
    ("[sensors]\nposition_std_m = 0.5\n", "sensors"),
    ('[[changes]]\nkind = "motor_efficiency"\ntime_s = 20.0\nside = "port"\nfactor = 0.5\n', "changes"),
    ('[[faults]]\nkind = "dropout"\nstart_s = 1.0\n', "faults"),
])
def test_a_simulator_table_beside_a_plant_of_your_own_is_one_line(tmp_path, capsys, monkeypatch, extra, field):
    """A plant of the user's own makes its own vessel, weather, sensors, period and damage: a
    table of the built-in simulator beside it was silently ignored (a [[changes]] entry never
    happened, yet the metrics would have counted a detection delay from it). Now it is refused
    in one line naming the table, exit 2, nothing written."""
    err = _run_own_plant(tmp_path, capsys, monkeypatch, module="table_plant", source=OWN_PLANT,
                         vessel='plant = "table_plant:Boat"\n' + extra)
    assert len(err) == 1 and err[0].startswith(f"c3d: error: {tmp_path / 's.toml'}: {field}: a table of the "
                                                "built-in simulator, not allowed with vessel.plant"), err
    assert not (tmp_path / "out").exists()


def _run_own_plant(tmp_path, capsys, monkeypatch, *, module: str, source: str, vessel: str) -> list[str]:
    """``c3d run`` (PID, 5 s) on a scenario whose ``[vessel]`` table is ``vessel``, with the plant
    module ``module`` written from ``source``; it must exit 2, and its stderr lines are returned."""
    (tmp_path / f"{module}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "b"\nduration_s = 5.0\n[goal]\nx_m = 1.0\ny_m = 1.0\n[vessel]\n' + vessel)
    assert main(["run", str(scenario), "--controller", "pid", "--out", str(tmp_path / "out")]) == 2
    return capsys.readouterr().err.strip().splitlines()


def test_a_plants_own_change_times_that_are_not_times_are_one_line(tmp_path, capsys, monkeypatch):
    """A plant of the user's own may say when it changes itself (change_times_s, for the
    metrics); anything but times >= 0 is refused in one line naming it, and no result is written."""
    err = _run_own_plant(tmp_path, capsys, monkeypatch, module="odd_plant", vessel='plant = "odd_plant:Boat"\n', source=(
        "from c3d_asv.vessel import Simulator\n"
        "class Boat:\n"
        "    change_times_s = ['soon']\n"
        "    def __init__(self):\n        self._s = Simulator()\n        self.control_dt = self._s.control_dt\n"
        "    def reset(self, *, seed=None, initial_pose=(0.0, 0.0, 0.0)):\n"
        "        return self._s.reset(seed=seed, initial_pose=initial_pose)\n"
        "    def step(self, command):\n        return self._s.step(command)\n"
        "    @property\n    def truth(self):\n        return self._s.truth\n"))
    assert err == ["c3d: error: vessel.plant: odd_plant:Boat.change_times_s must be a list of times >= 0 s, "
                   "got ['soon']"], err
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_a_controller_that_raises_mid_run_is_one_line_naming_it_and_the_time(tmp_path, capsys, monkeypatch):
    (tmp_path / "brittle_ctl.py").write_text(
        "import numpy as np\n"
        "class Brittle:\n"
        "    events = []\n"
        "    def __init__(self, name):\n        self.name, self.k = name, 0\n"
        "    def reset(self, *, goal):\n        self.k = 0\n"
        "    def status(self):\n        return {}\n"
        "    def command(self, obs):\n"
        "        self.k += 1\n"
        "        if self.k > 30:\n            raise KeyError('gain table')\n"
        "        return np.zeros(2)\n"
        "def make(name, *, scenario, plant, seed, quick):\n    return Brittle(name)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "out"
    assert main(["run", "nominal", "--controller", "brittle_ctl:make", "--duration", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller make: failed at t = 3.00 s: KeyError: 'gain table'" in err[0], err
    assert not (out / "metrics.json").exists()


@pytest.mark.parametrize("make, field", [
    (lambda: __import__("c3d_asv.vessel", fromlist=["ThrustCurve"]).ThrustCurve(max_forward_n=float("nan")),
     "ThrustCurve.max_forward_n"),
    (lambda: __import__("c3d_asv.vessel", fromlist=["ThrustCurve"]).ThrustCurve(max_forward_n=-250.0),
     "ThrustCurve.max_forward_n"),
    (lambda: __import__("c3d_asv.vessel", fromlist=["ThrustCurve"]).ThrustCurve(max_reverse_n=100.0),
     "ThrustCurve.max_reverse_n"),
    (lambda: __import__("c3d_asv.experiments.scenario", fromlist=["MetricSettings"]).MetricSettings(
        reach_radius_m=float("nan")), "metrics.reach_radius_m"),
    (lambda: __import__("c3d_asv.experiments.scenario", fromlist=["MetricSettings"]).MetricSettings(window_s=-1.0),
     "metrics.window_s"),
    (lambda: __import__("c3d_asv.koopman", fromlist=["EDMDcParams"]).EDMDcParams(seed=float("nan")), "EDMDcParams.seed"),
    (lambda: __import__("c3d_asv.koopman", fromlist=["EDMDcParams"]).EDMDcParams(ridge=float("inf")),
     "EDMDcParams.ridge"),
    (lambda: __import__("c3d_asv.koopman", fromlist=["EDMDcParams"]).EDMDcParams(ridge="1"), "EDMDcParams.ridge"),
    (lambda: __import__("c3d_asv.koopman", fromlist=["DKRParams"]).DKRParams(w="0.5"), "DKRParams.w"),
    (lambda: __import__("c3d_asv.koopman", fromlist=["DKRParams"]).DKRParams(val_fraction=None),
     "DKRParams.val_fraction"),
])
def test_parameter_classes_refuse_bad_values_naming_the_field(make, field):
    """Called from Python with a bad keyword, these accepted NaN, a negative thrust or a text
    seed silently, or failed with ``'<' not supported between 'float' and 'str'``."""
    from c3d_asv.errors import C3DInputError

    with pytest.raises(C3DInputError, match=field.replace(".", r"\.")):
        make()
