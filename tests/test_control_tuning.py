"""Tuning problems: reproducible by seed, never on evaluation seeds, changed vessels in range."""

from __future__ import annotations

import math

import pytest

from c3d_asv.control.tuning import FIRST_TUNING_SEED, changed_tuning_case, far_tuning_case, tuning_case
from c3d_asv.errors import ScenarioError
from c3d_asv.vessel import AddedLoad, MotorEfficiency, ThrusterAngle


def test_changed_cases_are_reproducible_and_in_the_documented_ranges():
    kinds = set()
    for seed in range(1100, 1140):
        case = changed_tuning_case(seed)
        assert case == changed_tuning_case(seed)
        base = tuning_case(seed)
        assert (case.goal, case.initial_pose, case.environment) == (base.goal, base.initial_pose, base.environment)
        assert base.changes == ()
        for c in case.changes:
            assert c.time_s == 2.0
            kinds.add(type(c))
            if isinstance(c, MotorEfficiency):
                assert 0.6 <= c.factor <= 1.0
            elif isinstance(c, ThrusterAngle):
                assert 8.0 <= abs(c.angle_deg) <= 25.0
            else:
                assert isinstance(c, AddedLoad) and 30.0 <= c.mass_kg <= 150.0
    assert kinds == {MotorEfficiency, ThrusterAngle, AddedLoad}
    assert changed_tuning_case(1100) != changed_tuning_case(1101)


@pytest.mark.parametrize("seed", [FIRST_TUNING_SEED - 1, 0, 9])
def test_evaluation_seeds_are_refused(seed):
    with pytest.raises(ScenarioError):
        changed_tuning_case(seed)
    with pytest.raises(ScenarioError):
        far_tuning_case(seed)


def test_far_cases_are_reproducible_and_in_the_documented_ranges():
    cases = [far_tuning_case(seed) for seed in range(3000, 3040)]
    assert cases[0] == far_tuning_case(3000) and cases[0] != cases[1]
    for c in cases:
        assert 30.0 <= math.hypot(c.goal[0], c.goal[1]) <= 90.0 and c.changes == ()
        wind, waves = c.environment.wind, c.environment.waves
        assert 0.0 <= wind.speed_mps <= 4.0 and waves.enabled and 0.0 <= waves.amplitude_m <= 0.08
        turn = (waves.direction_deg - wind.direction_deg + 180.0) % 360.0 - 180.0
        assert abs(turn) <= 30.0 and -180.0 <= waves.direction_deg < 180.0


def test_calibration_cases_take_the_operating_weather_and_keep_the_tuning_problems_otherwise():
    from dataclasses import replace

    from c3d_asv.control.tuning import calibration_case
    from c3d_asv.vessel import Current, Environment, WaveDrift, Wind

    breeze = Environment(wind=Wind(speed_mps=2.0, direction_deg=190.0))
    for seed in range(1000, 1010):
        assert calibration_case(seed) == tuning_case(seed)
        assert calibration_case(seed, environment=breeze) == tuning_case(seed)
    gale = Environment(wind=Wind(speed_mps=8.0, direction_deg=30.0, gust_std_mps=0.7, gust_tau_s=3.0),
                       waves=WaveDrift(enabled=True, amplitude_m=0.2, direction_deg=50.0),
                       current=Current(speed_mps=0.3, direction_deg=-60.0))
    speeds = []
    for seed in range(1000, 1040):
        base, case = tuning_case(seed), calibration_case(seed, environment=gale)
        assert (case.goal, case.initial_pose, case.changes) == (base.goal, base.initial_pose, base.changes)
        w = case.environment.wind
        assert w.direction_deg == base.environment.wind.direction_deg      # random directions stay
        assert w.speed_mps == pytest.approx(base.environment.wind.speed_mps * 2.5)  # [0, 4] -> [0, 10] m/s
        assert (w.gust_std_mps, w.gust_tau_s) == (0.7, 3.0)
        # waves and current keep their directions relative to the wind
        def relative(direction):
            return (direction - w.direction_deg + 180.0) % 360.0 - 180.0
        assert relative(case.environment.waves.direction_deg) == pytest.approx(20.0)
        assert relative(case.environment.current.direction_deg) == pytest.approx(-90.0)
        assert replace(case.environment.waves, direction_deg=50.0) == gale.waves
        speeds.append(w.speed_mps)
    assert max(speeds) > 8.0 and min(speeds) < 4.0
    # directions near the ends of the allowed range stay in it once turned with the wind
    edge = Environment(wind=Wind(speed_mps=3.0, direction_deg=-170.0, gust_std_mps=0.5),
                       waves=WaveDrift(enabled=True, amplitude_m=0.1, direction_deg=355.0),
                       current=Current(speed_mps=0.2, direction_deg=-355.0))
    for seed in range(1000, 1040):
        env = calibration_case(seed, environment=edge).environment
        assert -180.0 <= env.waves.direction_deg < 180.0 and -180.0 <= env.current.direction_deg < 180.0
        assert (env.waves.direction_deg - env.wind.direction_deg) % 360.0 == pytest.approx((355.0 + 170.0) % 360.0)
    with pytest.raises(ScenarioError, match="environment"):
        calibration_case(1000, environment="gale")


def test_launch_changed_cases_change_the_vessel_on_shore_and_retrain_by_hand():
    from c3d_asv.control.tuning import launch_changed_tuning_case
    from c3d_asv.vessel import EngineTrim

    kinds = set()
    for seed in range(1100, 1140):
        case = launch_changed_tuning_case(seed)
        assert case == launch_changed_tuning_case(seed) and case.manual_retrain_s == (1.0,)
        base = tuning_case(seed)
        assert (case.goal, case.initial_pose, case.environment) == (base.goal, base.initial_pose, base.environment)
        trims = [c for c in case.changes if isinstance(c, EngineTrim)]
        assert len(trims) == 1 and trims[0].time_s == 0.0 and 10.0 <= trims[0].trim_deg <= 35.0
        for c in case.changes:
            kinds.add(type(c))
            if isinstance(c, AddedLoad):
                assert c.time_s == 0.0 and 10.0 <= c.mass_kg <= 60.0 and 0.3 <= abs(c.y_m) <= 1.0
            elif isinstance(c, MotorEfficiency):
                assert c.time_s == 2.0 and 0.7 <= c.factor <= 0.95
    assert kinds == {EngineTrim, AddedLoad, MotorEfficiency}
    with pytest.raises(ScenarioError):
        launch_changed_tuning_case(FIRST_TUNING_SEED - 1)


def test_evaluate_case_presses_the_manual_retrain_at_its_times():
    """The case's manual retrains reach the controller once each, at the first step at or after
    their time; a controller without ``trigger_retrain`` runs as usual."""
    from dataclasses import replace

    import numpy as np

    from c3d_asv.control.tuning import evaluate_case

    class Hold:
        def __init__(self):
            self.events, self.pressed, self.t = [], [], 0.0

        def reset(self, *, goal):
            pass

        def command(self, obs):
            self.t = float(obs.t)
            return np.zeros(2)

        def trigger_retrain(self, *, reason):
            self.pressed.append((self.t, reason))

    case = replace(tuning_case(1000), manual_retrain_s=(2.05, 1.0))
    made = []
    evaluate_case(lambda sim: made.append(Hold()) or made[-1], case, duration_s=5.0)
    # pressed before the command of the step: the controller last saw the step before
    assert [p for _, p in made[0].pressed] == ["manual", "manual"]
    assert [round(t, 1) for t, _ in made[0].pressed] == [0.9, 2.0]

    class NoRetrain(Hold):
        trigger_retrain = None

    m = evaluate_case(lambda sim: NoRetrain(), case, duration_s=5.0)
    assert "mean_distance_error_m" in m


def test_coordinate_search_scores_every_family_of_problems():
    """The search's cost is the mean objective over the nominal, changed and launch-changed
    problems it is given (checked against evaluating them one by one, with the PID baseline)."""
    import numpy as np

    from c3d_asv.control.pid import PIDController, PIDParams
    from c3d_asv.control.tuning import coordinate_search, evaluate_case, launch_changed_tuning_case, objective

    def make(params):
        return lambda sim: PIDController(params=params)

    one = [objective(evaluate_case(make(PIDParams()), case)) for case in
           (tuning_case(1000), changed_tuning_case(1100), launch_changed_tuning_case(1200))]
    assert len(set(one)) == 3  # three different problems
    _, cost = coordinate_search(make_controller=make, start=PIDParams(), grid={}, seeds=[1000],
                                changed_seeds=[1100], launch_seeds=[1200], passes=0)
    assert cost == np.mean(one)
