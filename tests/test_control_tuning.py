"""Tuning problems: reproducible by seed, never on evaluation seeds, changed vessels in range."""

from __future__ import annotations

import pytest

from c3d_asv.control.tuning import FIRST_TUNING_SEED, changed_tuning_case, tuning_case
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
