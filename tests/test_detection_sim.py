"""Detectors on simulator streams, evaluation bookkeeping, river baselines and the figure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from c3d_asv.detection import CompositeDetector, DetectorParams, plot_detector
from c3d_asv.detection.baselines import RiverBaseline, residual_source, tune_baseline
from c3d_asv.detection.evaluation import (
    Stream,
    evaluate,
    excited_stream,
    matched_filter_delay,
    matched_filter_reference,
    run_stream,
    scenario_changes,
    station_keeping_stream,
)
from c3d_asv.errors import C3DInputError


@pytest.fixture(scope="module")
def primed():
    prime = [excited_stream(seed=s, duration_s=150.0) for s in (900, 901, 902)]
    params = DetectorParams(input_delay_steps=4, state_scale=(0.5, 0.4, 0.18), input_scale=(0.5, 0.5),
                            residual_h=8.0)
    det = CompositeDetector(params)
    det.prime([s.as_pair() for s in prime])
    return det, prime, params


def test_change_acts_at_its_time_and_seeds_reproduce():
    base = excited_stream(seed=5, duration_s=6.0)
    changed = excited_stream(seed=5, duration_s=6.0, kind="rudder", change_time_s=3.0)
    k = int(round(3.0 / base.dt))
    np.testing.assert_array_equal(base.nu[: k + 1], changed.nu[: k + 1])
    np.testing.assert_array_equal(base.a, changed.a)
    assert np.abs(base.nu[k + 5:] - changed.nu[k + 5:]).max() > 0.01
    (change,) = scenario_changes(kind="rudder", time_s=3.0)
    assert change.kind == "thruster_angle" and change.time_s == 3.0 and change.angle_deg == 18.0
    with pytest.raises(C3DInputError):
        excited_stream(seed=1, duration_s=1.0, kind="rudder")
    with pytest.raises(C3DInputError):
        scenario_changes(kind="flood", time_s=1.0)


class _AlarmAt:
    """A fake detector that raises its alarm on the given update indices."""

    def __init__(self, hits):
        self.hits = set(hits)
        self.k = -1
        self.warmed_up = True
        self.drift_detected = False

    def update(self, nu_k, a_k, nu_next, tracking_error):
        self.k += 1
        self.drift_detected = self.k in self.hits
        return self


def _stream(n=100, change=None):
    t = np.arange(n + 1) * 0.1
    return Stream(nu=np.zeros((n + 1, 3)), a=np.zeros((n, 2)), tracking_error=np.zeros(n), t=t,
                  change_time_s=change, kind="nominal" if change is None else "rudder", seed=0)


def test_delay_is_alarm_sample_time_minus_change_time():
    r, _ = run_stream(_AlarmAt({10, 40, 41, 42}), _stream(change=3.0))
    # alarms at updates 10 (t = 1.1 s: early) and 40-42 (one rising edge at t = 4.1 s)
    assert r.alarms_s == (pytest.approx(1.1), pytest.approx(4.1))
    assert r.early_alarms == 1 and r.delay_s == pytest.approx(1.1)
    r, _ = run_stream(_AlarmAt({5}), _stream(change=3.0))
    assert math.isinf(r.delay_s) and r.early_alarms == 1
    r, _ = run_stream(_AlarmAt({5, 6, 50}), _stream())
    assert r.early_alarms == 2 and math.isnan(r.delay_s) and r.warm_hours == pytest.approx(10.0 / 3600)


def test_primed_detector_finds_rudder_change_without_false_alarm(primed):
    det, _, _ = primed
    summary = evaluate(
        det,
        change_streams=[excited_stream(seed=s, duration_s=25.0, kind="rudder", change_time_s=10.0) for s in (31, 32)],
        nominal_streams=[excited_stream(seed=33, duration_s=120.0)],
    )
    assert summary.false_alarms == 0 and summary.early_alarms == 0
    assert all(0.0 <= d <= 10.0 for d in summary.delays_all_s["rudder"])
    assert summary.nominal_hours == pytest.approx(120.0 / 3600, rel=0.05)


def test_matched_filter_reference_is_faster_for_larger_changes():
    rudder = matched_filter_delay(seed=7, kind="rudder", change_time_s=5.0, duration_s=20.0)
    huge = matched_filter_delay(seed=7, kind="rudder", change_time_s=5.0, duration_s=20.0, snr=1e9)
    assert 0.0 < rudder < 10.0 and math.isinf(huge)


def _pid_run(scenario, *, seed=3, duration_s=20.0):
    from c3d_asv.experiments.run import run_scenario
    from c3d_asv.experiments.study import build_controller

    plant = scenario.make_plant()
    ctl = build_controller("pid", scenario=scenario, plant=plant, seed=seed)
    return run_scenario(scenario, ctl, seed=seed, duration_s=duration_s, plant=plant)


def test_matched_filter_reference_on_a_runs_commands_is_sooner_for_a_larger_change():
    import dataclasses

    from c3d_asv.experiments.scenario import load_scenario

    sc = load_scenario("motor")  # starboard motor efficiency 0.8 at t = 2 s
    res = _pid_run(sc)
    d = res.metrics["matched_filter_delay_s"]
    assert d == matched_filter_reference(scenario=sc, seed=3, commands=res.commands, true_nu=res.true_nu,
                                         times=res.t)
    assert 0.0 < d < 10.0
    assert math.isinf(matched_filter_reference(scenario=sc, seed=3, commands=res.commands, true_nu=res.true_nu,
                                               times=res.t, snr=1e9))
    worse = dataclasses.replace(sc, changes=tuple(dataclasses.replace(c, factor=0.4) for c in sc.changes))
    res_worse = _pid_run(worse)
    assert 0.0 < res_worse.metrics["matched_filter_delay_s"] < d
    # a run that the replay does not reproduce before the change has no reference, nor has a run without change
    moved = res.true_nu.copy()
    moved[5] += 0.01
    assert matched_filter_reference(scenario=sc, seed=3, commands=res.commands, true_nu=moved, times=res.t) is None
    assert _pid_run(load_scenario("nominal"), duration_s=5.0).metrics["matched_filter_delay_s"] is None


def test_station_keeping_stream_records_commands_and_tracking_error():
    s = station_keeping_stream(seed=3, duration_s=20.0)
    assert s.mode == "station_keeping" and s.a.shape == (200, 2) and s.nu.shape == (201, 3)
    assert np.all(np.abs(s.a) <= 1.0) and np.all(np.isfinite(s.tracking_error))
    assert s.tracking_error[:20].mean() > 0.0  # accelerating toward the goal: not tracking yet


def test_baseline_follows_the_detector_interface_and_tuning_holds(primed):
    _, prime, params = primed
    src = residual_source(params)
    src.prime([s.as_pair() for s in prime])
    tuning = [excited_stream(seed=s, duration_s=100.0) for s in (41, 42)]
    grid = (200.0, 50.0, 20.0, 8.0, 3.0, 1.0, 0.3)
    value, trials = tune_baseline("page_hinkley", src, tuning, target_per_hour=0.1, grid=grid)
    assert trials[-1]["alarms"] > 0 or trials[-1]["value"] == grid[-1]
    passing = [t for t in trials if t["alarms"] == 0]
    assert value == passing[-1]["value"]
    base = RiverBaseline(kind="page_hinkley", value=value, residual=src)
    assert sum(run_stream(base, s)[0].early_alarms for s in tuning) == 0
    # after the rudder change the observer innovation grows much more than the one-step
    # residual (which is dominated by the sensor noise of two consecutive samples)
    bent = excited_stream(seed=43, duration_s=40.0, kind="rudder", change_time_s=10.0)
    obs_src = residual_source(params, residual="observer")
    obs_src.prime([s.as_pair() for s in prime])
    growth = {}
    for name, provider in (("one_step", src), ("observer", obs_src)):
        _, tr = run_stream(RiverBaseline(kind="page_hinkley", value=value, residual=provider), bent, record=True)
        x, t = np.asarray(tr["decision"]), np.asarray(tr["t"])
        growth[name] = np.nanmean(x[t > 12.0]) / np.nanmean(x[(t > 3.0) & (t <= 10.0)])
    assert growth["observer"] > 1.5 and growth["observer"] > growth["one_step"] + 0.3
    with pytest.raises(C3DInputError):
        RiverBaseline(kind="cusum", value=1.0, residual=src)


def test_plot_detector_draws_threshold_change_and_alarm(tmp_path):
    import matplotlib.pyplot as plt

    t = np.arange(100) * 0.1
    y = np.where(t < 5.0, 1.0, 3.0)
    path = tmp_path / "cpd.png"
    fig = plot_detector(t, y, 2.0, 2.0, 5.1, path)
    ax = fig.axes[0]
    horizontal = [ln for ln in ax.lines if np.allclose(ln.get_ydata(), 2.0)]
    vertical = sorted(float(ln.get_xdata()[0]) for ln in ax.lines if np.ptp(ln.get_xdata()) == 0)
    assert horizontal and vertical == [2.0, 5.1]
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plt.close(fig)
    with pytest.raises(C3DInputError):
        plot_detector(t, y[:-1], 2.0, None, None, path)
    with pytest.raises(C3DInputError):
        plot_detector(t, y, 2.0, None, None, tmp_path / "missing" / "x.png")


def _alarms(det, nu, a, pairs):
    hits = []
    for i, (k_from, k_to) in enumerate(pairs):
        det.update(nu[k_from], a[k_from], nu[k_to], 0.0)
        if det.drift_detected:
            hits.append(i)
    return hits


def test_dropout_restarts_the_stream_instead_of_alarming(primed):
    det, _, _ = primed
    s = excited_stream(seed=51, duration_s=60.0)
    # samples 300..339 never arrive: the update after the gap pairs nu[340] -> nu[341]
    pairs = [(k, k + 1) for k in range(0, 299)] + [(k, k + 1) for k in range(340, 599)]
    d = det.copy()
    assert _alarms(d, s.nu, s.a, pairs[:299]) == []
    assert d.warmed_up
    d.update(s.nu[340], s.a[340], s.nu[341], 0.0)
    assert not d.warmed_up  # a new stream: delay line and observer refill
    assert _alarms(d, s.nu, s.a, pairs[300:]) == [] and d.warmed_up


def test_single_measurement_outlier_is_ignored_but_a_lasting_offset_alarms(primed):
    det, _, _ = primed
    s = excited_stream(seed=52, duration_s=60.0)
    pairs = [(k, k + 1) for k in range(599)]
    one = s.nu.copy()
    one[400, 0] += 1.0  # a single 1 m/s surge outlier
    assert _alarms(det.copy(), one, s.a, pairs) == []
    lasting = s.nu.copy()
    lasting[400:, 0] += 1.0  # the surge reading is off by 1 m/s from sample 400 on
    hits = _alarms(det.copy(), lasting, s.a, pairs)
    assert hits and 400 <= hits[0] <= 460


def test_in_a_current_the_push_estimate_stops_false_alarms_and_a_bent_thruster_still_alarms():
    """Station keeping in a 0.2 m/s current: the reference model primed in still water."""
    import dataclasses

    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.vessel import Current

    base = load_scenario("nominal")
    current = dataclasses.replace(base, environment=dataclasses.replace(
        base.environment, current=Current(speed_mps=0.2, direction_deg=60.0)))
    prime = [excited_stream(seed=s, duration_s=150.0).as_pair() for s in (900, 901, 902)]
    nominal = [station_keeping_stream(seed=s, duration_s=120.0, scenario=current) for s in (40, 41)]
    bent = [station_keeping_stream(seed=s, duration_s=40.0, scenario=current, kind="rudder", change_time_s=10.0)
            for s in (43, 44)]

    def summary(window_s):
        params = DetectorParams(input_delay_steps=4, state_scale=(0.5, 0.4, 0.18), input_scale=(0.5, 0.5),
                                residual_h=8.0, tests=("residual",), push_window_s=window_s)
        det = CompositeDetector(params)
        det.prime(prime)
        return evaluate(det, change_streams=bent, nominal_streams=nominal)

    without = summary(0.0)
    assert without.false_alarms >= 5  # over ground, the current looks like a changed vessel
    carried = summary(10.0)
    assert carried.false_alarms == 0 and carried.early_alarms == 0
    assert all(0.0 <= d <= 3.0 for d in carried.delays_all_s["rudder"])
