"""The complementary pose filter (control/navigation.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from c3d_asv.control.navigation import PoseFilter, PoseFilterParams
from c3d_asv.errors import ScenarioError


def _track(n=600, dt=0.1, u=0.5, r=0.05):
    """A unicycle turning at r with surge u: true poses and body velocities."""
    x = y = psi = 0.0
    poses, vels = [], []
    for _ in range(n):
        poses.append((x, y, psi))
        vels.append((u, 0.0, r))
        x += dt * u * math.cos(psi)
        y += dt * u * math.sin(psi)
        psi += dt * r
    return np.array(poses), np.array(vels)


def test_filter_reduces_position_noise_as_documented_and_follows_the_motion():
    rng = np.random.default_rng(4)
    poses, vels = _track()
    sigma = 0.18
    params = PoseFilterParams(enabled=True, position_tau_s=2.0)
    f = PoseFilter(params=params)
    errs = []
    for k, (p, v) in enumerate(zip(poses, vels)):
        meas = p + np.array([sigma * rng.normal(), sigma * rng.normal(), 0.008 * rng.normal()])
        est = f.update(t=0.1 * k, eta=meas, nu=v + 0.013 * rng.normal(size=3), pose_stamp=0.1 * k)
        if k > 100:
            errs.append(np.hypot(est[0] - p[0], est[1] - p[1]))
    lam = 1.0 - math.exp(-0.1 / 2.0)
    predicted = sigma * math.sqrt(lam / (2.0 - lam)) * math.sqrt(2.0)  # radial error of two axes, rms
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms < 0.3 * sigma * math.sqrt(2.0)          # far below the raw fix
    assert rms == pytest.approx(predicted, rel=0.35)   # and about the documented level


def test_a_held_fix_is_not_used_twice_and_a_jump_reinitialises():
    f = PoseFilter(params=PoseFilterParams(enabled=True, reset_distance_m=5.0))
    f.update(t=0.0, eta=(0.0, 0.0, 0.0), nu=(1.0, 0.0, 0.0), pose_stamp=0.0)
    # the same (old) fix again: pure prediction with the velocity
    x, y, _ = f.update(t=0.1, eta=(0.0, 0.0, 0.0), nu=(1.0, 0.0, 0.0), pose_stamp=0.0)
    assert x == pytest.approx(0.1) and y == 0.0
    # a fix 20 m away: a restart, not a slow slide toward it
    x, y, _ = f.update(t=0.2, eta=(20.0, 0.0, 0.0), nu=(1.0, 0.0, 0.0), pose_stamp=0.2)
    assert (x, y) == (20.0, 0.0)
    f.reset()
    assert np.isnan(f.estimate).all()


def test_disabled_filter_passes_each_new_fix_through_and_predicts_between_fixes():
    f = PoseFilter(params=PoseFilterParams(enabled=False))
    assert f.update(t=1.0, eta=(1.0, 2.0, 3.0), nu=(0.0, 0.0, 0.0), pose_stamp=0.5) == (1.0, 2.0, 3.0)
    # a new fix far from the prediction is still used as it is (no filtering, no reset rule)
    assert f.update(t=1.1, eta=(9.0, 2.0, 0.0), nu=(1.0, 0.0, 0.0), pose_stamp=1.1) == (9.0, 2.0, 0.0)
    # the same fix again: carried forward with the body velocity (heading 0: along x; yaw rate)
    x, y, psi = f.update(t=1.3, eta=(9.0, 2.0, 0.0), nu=(1.0, 0.5, 0.1), pose_stamp=1.1)
    assert (x, y, psi) == pytest.approx((9.2, 2.1, 0.02))


@pytest.mark.parametrize("field,value", [("position_tau_s", 0.0), ("heading_tau_s", math.inf),
                                         ("reset_distance_m", -1.0), ("enabled", 1)])
def test_bad_settings_raise_a_named_error(field, value):
    with pytest.raises(ScenarioError, match=field):
        PoseFilterParams(**{field: value})


def test_with_a_poor_gps_the_filter_keeps_the_heading_steady_in_closed_loop():
    """On the simulator with a 1 m position noise (five times the paper's), the filtered pose
    keeps both controllers' heading error a fraction of the raw fix's."""
    from dataclasses import replace

    from c3d_asv.control.cascade import CascadeParams
    from c3d_asv.control.pid import PIDController, PIDParams
    from c3d_asv.experiments.run import run_scenario
    from c3d_asv.experiments.scenario import load_scenario

    sc = load_scenario("nominal")
    sc = replace(sc, sensors=replace(sc.sensors, position_std_m=1.0))
    heading = {}
    for enabled in (False, True):
        cascade = CascadeParams(pose_filter=PoseFilterParams(enabled=enabled))
        m = run_scenario(sc, PIDController(params=PIDParams(), cascade=cascade), seed=1000, duration_s=120.0).metrics
        heading[enabled] = m["mean_heading_error_deg"]
    assert heading[True] < 0.3 * heading[False]
