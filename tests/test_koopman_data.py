"""Transition data sets: validation, files, segments, splits, collection from plants."""

from __future__ import annotations

import numpy as np
import pytest

from c3d_asv.errors import CommandError, DataError
from c3d_asv.koopman import CSV_HEADER, TransitionSet, collect
from c3d_asv.koopman.toys import LinearToy
from c3d_asv.vessel import Simulator
from c3d_asv.vessel.observation import Observation


def _set(n=20, episode=0, t0=0.0, seed=0):
    rng = np.random.default_rng(seed)
    nu = rng.normal(size=(n + 1, 3))
    return TransitionSet.from_trajectory(t=t0 + 0.1 * np.arange(n + 1), nu=nu, a=rng.uniform(-1, 1, (n, 2)),
                                         episode=episode)


def test_from_trajectory_chains_rows():
    ts = _set(10)
    assert len(ts) == 10
    np.testing.assert_array_equal(ts.nu_next[:-1], ts.nu[1:])
    assert ts.dt == pytest.approx(0.1)
    assert ts.segments() == [(0, 10)]


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_save_load_round_trip(tmp_path, suffix):
    ts = TransitionSet.concat([_set(15, seed=1), _set(7, seed=2)])
    path = ts.save(tmp_path / f"d{suffix}")
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    back = TransitionSet.load(path)
    for name in ("t", "nu", "a", "nu_next", "episode"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ts, name))


def test_csv_header_is_documented(tmp_path):
    path = _set(3).save(tmp_path / "d.csv")
    assert path.read_text().splitlines()[0] == ",".join(CSV_HEADER)
    assert CSV_HEADER == ("t", "u", "v", "r", "a_port", "a_stbd", "u_next", "v_next", "r_next", "episode")


def test_bad_files_name_the_file_and_the_problem(tmp_path):
    (tmp_path / "hdr.csv").write_text("t,u,v\n0,1,2\n")
    with pytest.raises(DataError, match=r"hdr\.csv.*header"):
        TransitionSet.load(tmp_path / "hdr.csv")
    good = _set(4).save(tmp_path / "ok.csv").read_text().splitlines()
    (tmp_path / "short.csv").write_text("\n".join(good[:2] + [good[2][:10]]) + "\n")
    with pytest.raises(DataError, match=r"short\.csv.*line 3"):
        TransitionSet.load(tmp_path / "short.csv")
    (tmp_path / "nan.csv").write_text("\n".join(good[:2] + [good[2].replace(good[2].split(",")[1], "nan", 1)]) + "\n")
    with pytest.raises(DataError, match=r"nan\.csv.*non-finite"):
        TransitionSet.load(tmp_path / "nan.csv")
    raw = _set(50).save(tmp_path / "ok.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[:200])
    with pytest.raises(DataError, match=r"cut\.npz"):
        TransitionSet.load(tmp_path / "cut.npz")
    np.savez(tmp_path / "miss.npz", t=np.zeros(2))
    with pytest.raises(DataError, match=r"miss\.npz.*missing arrays"):
        TransitionSet.load(tmp_path / "miss.npz")
    with pytest.raises(DataError, match="no such"):
        TransitionSet.load(tmp_path / "absent.npz")
    with pytest.raises(DataError, match="suffix"):
        TransitionSet.load(tmp_path / "ok.npz").save(tmp_path / "x.txt")


def test_validation_rejects_bad_values():
    ts = _set(5)
    with pytest.raises(DataError, match="outside"):
        TransitionSet(t=ts.t, nu=ts.nu, a=ts.a * 3, nu_next=ts.nu_next, episode=ts.episode)
    with pytest.raises(DataError, match=r"shape"):
        TransitionSet(t=ts.t, nu=ts.nu[:, :2], a=ts.a, nu_next=ts.nu_next, episode=ts.episode)
    with pytest.raises(DataError, match="strictly increasing"):
        TransitionSet(t=ts.t[::-1], nu=ts.nu, a=ts.a, nu_next=ts.nu_next, episode=ts.episode)
    with pytest.raises(DataError, match="integers"):
        TransitionSet(t=ts.t, nu=ts.nu, a=ts.a, nu_next=ts.nu_next, episode=ts.episode + 0.5)
    assert not ts.nu.flags.writeable


def test_concat_renumbers_episodes_and_segments_break():
    a, b = _set(6, episode=0, seed=1), _set(4, episode=0, seed=2)
    c = TransitionSet.concat([a, b])
    assert sorted(set(c.episode.tolist())) == [0, 1]
    assert c.segments() == [(0, 6), (6, 10)]


def test_segments_break_at_gaps_and_split_by_time():
    ts = _set(20)
    keep = np.ones(20, bool)
    keep[8] = False  # a dropped sample
    gap = ts.subset(keep)
    assert gap.segments() == [(0, 8), (8, 19)]
    first, second = gap.split(fraction=0.75)
    assert len(first) + len(second) == 19
    # the first 75 % of each segment (in time) to the first set, each tail to the second
    np.testing.assert_allclose(second.t, [0.6, 0.7, 1.7, 1.8, 1.9])
    np.testing.assert_allclose(first.t, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6])


def test_collect_records_linear_toy():
    plant = LinearToy()
    cmds = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    ts = collect(plant, cmds, seed=0)
    assert len(ts) == 50
    np.testing.assert_allclose(ts.nu_next, ts.nu @ plant.A.T + cmds @ plant.B.T, atol=1e-12)
    np.testing.assert_allclose(ts.t, 0.1 * np.arange(50))
    with pytest.raises(CommandError):
        collect(plant, np.full((3, 2), 2.0), seed=0)


class _FaultyPlant(LinearToy):
    """Reports NaN velocity at one step (a sensor fault)."""

    def step(self, command):
        obs = super().step(command)
        if self._k == 5:
            return Observation(t=obs.t, eta=obs.eta, nu=np.full(3, np.nan), pose_stamp=obs.t, velocity_stamp=obs.t)
        return obs


def test_collect_drops_faulty_measurements():
    ts = collect(_FaultyPlant(), np.random.default_rng(0).uniform(-1, 1, (10, 2)), seed=0)
    assert len(ts) == 8  # transitions 4->5 and 5->6 dropped
    assert ts.segments() == [(0, 4), (4, 8)]


def test_collect_on_simulator_records_measurements_not_truth():
    sim = Simulator()
    cmds = np.tile([0.8, 0.6], (100, 1))
    ts = collect(sim, cmds, seed=3)
    assert ts.dt == pytest.approx(sim.control_dt)
    final_truth = sim.truth.nu
    err = ts.nu_next[-1] - final_truth
    assert 0 < np.abs(err[0]) < 0.1  # measurement noise (0.013 m/s), not the exact state
    assert ts.nu_next[-1, 0] > 0.5  # moving forward under forward thrust
