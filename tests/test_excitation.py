"""Random-walk excitation and step-response identification."""

from __future__ import annotations

import numpy as np
import pytest

from c3d_asv.errors import C3DInputError, DataError
from c3d_asv.excitation import RandomWalk, RandomWalkParams, RandomWalkSource
from c3d_asv.excitation.plots import plot_excitation, plot_step_response
from c3d_asv.excitation.step_response import StepTest, fit_step_response, run_step_test
from c3d_asv.vessel import Simulator, wamv16


def test_random_walk_shape_bounds_and_hold():
    a = RandomWalk().generate(n_steps=600, control_dt=0.1, seed=4)
    assert a.shape == (600, 2)
    assert np.abs(a).max() <= 1.0
    blocks = a.reshape(60, 10, 2)
    assert np.all(blocks == blocks[:, :1, :])  # held for 1 s (10 control periods)
    assert np.mean(np.any(np.diff(blocks[:, 0, :], axis=0) != 0, axis=1)) > 0.9  # and changes each second
    assert abs(np.corrcoef(a[::10].T)[0, 1]) < 0.3  # port and starboard are independent walks


def test_random_walk_hold_with_other_control_period():
    a = RandomWalk(RandomWalkParams(hold_s=1.0)).generate(n_steps=100, control_dt=0.25, seed=0)
    blocks = a.reshape(25, 4, 2)
    assert np.all(blocks == blocks[:, :1, :])


def test_random_walk_is_seeded_and_source_matches():
    rw = RandomWalk()
    a1 = rw.generate(n_steps=300, control_dt=0.1, seed=7)
    np.testing.assert_array_equal(a1, rw.generate(n_steps=300, control_dt=0.1, seed=7))
    assert not np.array_equal(a1, rw.generate(n_steps=300, control_dt=0.1, seed=8))
    src = RandomWalkSource(rw.params, seed=7, control_dt=0.1)
    np.testing.assert_array_equal(np.array([src.next() for _ in range(300)]), a1)


def test_random_walk_statistics_match_design():
    p = RandomWalkParams(std=0.2)  # small enough never to saturate
    a = RandomWalk(p).generate(n_steps=200_000, control_dt=0.1, seed=1)
    assert np.abs(a).max() < 1.0
    assert a.std() == pytest.approx(0.2, rel=0.08)
    assert p.stationary_std() == pytest.approx(0.2, rel=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(p.A_z))) < 1.0
    # little energy in the thrusters' band (above 0.6 Hz; what remains comes from the 1 Hz
    # hold's steps), and the periodogram agrees with the design spectrum
    x = a[:, 0] - a[:, 0].mean()
    f = np.fft.rfftfreq(len(x), d=0.1)
    psd = np.abs(np.fft.rfft(x)) ** 2
    high = psd[f > 0.6].sum() / psd.sum()
    design = p.spectrum(f)
    assert high < 0.08
    assert high == pytest.approx(design[f > 0.6].sum() / design.sum(), abs=0.015)
    low = psd[f < p.corner_hz].sum() / psd.sum()
    assert low == pytest.approx(design[f < p.corner_hz].sum() / design.sum(), abs=0.03)
    # the -3 dB bandwidth of the held signal is near the corner
    assert 0.5 * p.corner_hz < p.bandwidth_hz() < 1.2 * p.corner_hz


def test_random_walk_params_validation():
    with pytest.raises(C3DInputError, match="Nyquist"):
        RandomWalkParams(corner_hz=0.6, hold_s=1.0)
    with pytest.raises(C3DInputError, match="std"):
        RandomWalkParams(std=-1.0)
    with pytest.raises(C3DInputError, match="mean"):
        RandomWalkParams(mean=(2.0, 0.0))
    with pytest.raises(C3DInputError, match="seed"):
        RandomWalk().generate(n_steps=3, control_dt=0.1, seed=-1)
    with pytest.raises(C3DInputError, match="control_dt"):
        RandomWalkSource(RandomWalkParams(), seed=0, control_dt=0.0)


def test_covering_places_corner_between_poles():
    p = RandomWalkParams.covering(vessel_pole_hz=0.05, thruster_pole_hz=0.6)
    assert 0.05 < p.corner_hz < 0.6
    assert p.bandwidth_hz() > 0.05
    fast_vessel = RandomWalkParams.covering(vessel_pole_hz=2.0)
    assert fast_vessel.corner_hz < 0.5 / fast_vessel.hold_s


def _synthetic(k=2.0, tau1=3.0, tau2=0.3, delay=0.6, noise=0.01, seed=0):
    from c3d_asv.excitation.step_response import _response

    t = np.arange(0.0, 40.0, 0.1)
    y = _response(t, k, tau1, tau2, delay, 0.1, 5.0, 0.8)
    y = y + noise * np.random.default_rng(seed).standard_normal(t.size)
    return StepTest(t=t, command=np.where(t >= 5.0, 0.8, 0.0), response=y, step_time_s=5.0, amplitude=0.8)


def test_fit_recovers_synthetic_two_pole_delay():
    fit = fit_step_response(_synthetic())
    assert fit.gain == pytest.approx(2.0, rel=0.02)
    assert fit.tau_slow_s == pytest.approx(3.0, rel=0.05)
    assert fit.tau_fast_s == pytest.approx(0.3, abs=0.1)
    assert fit.delay_s == pytest.approx(0.6, abs=0.1)
    assert fit.poles_hz[0] < fit.poles_hz[1]
    h = fit.frequency_response(np.array([0.0]))
    assert abs(h[0]) == pytest.approx(fit.gain)


def test_fit_rejects_flat_response():
    t = np.arange(0.0, 20.0, 0.1)
    flat = StepTest(t=t, command=np.ones_like(t), response=np.zeros_like(t), step_time_s=2.0, amplitude=1.0)
    with pytest.raises(DataError, match="did not move"):
        fit_step_response(flat)


@pytest.mark.parametrize("delay", [0.4, 0.8])
def test_step_identification_on_simulator_finds_the_delay(delay):
    params = wamv16().with_overrides(input_delay_s=delay)
    test = run_step_test(Simulator(params=params), command=1.0, duration_s=30.0, seed=2)
    fit = fit_step_response(test)
    assert abs(fit.delay_s - params.input_delay_s) <= 0.1
    # steady surge of the WAM-V under full forward thrust (2 x 242.67 N): about 2.26 m/s
    assert fit.gain == pytest.approx(2.26, rel=0.03)
    assert fit.rmse < 0.03


def test_figures_are_written_atomically(tmp_path):
    p = RandomWalkParams()
    a = RandomWalk(p).generate(n_steps=1200, control_dt=0.1, seed=0)
    out = plot_excitation(a, control_dt=0.1, path=tmp_path / "exc.png", params=p, poles_hz=(0.1, 0.6))
    test = _synthetic()
    out2 = plot_step_response(test, fit_step_response(test), path=tmp_path / "step.png")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["exc.png", "step.png"]
    for path in (out, out2):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(C3DInputError):
        plot_excitation(a[:2], control_dt=0.1, path=tmp_path / "bad.png")
