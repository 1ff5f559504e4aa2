"""Interrupted work loses nothing.

Models, data sets and results are written to a temporary file in the same folder and renamed
over the old one, so a crash at any point of a write (the serializer failing half-way, the
process dying before the rename, a SIGKILL) leaves the previous file exactly as it was, and
no half-written file under the real name. A study whose stored run was damaged recomputes
that run only. (A study killed with SIGKILL mid-way and resumed is tested in
``test_study_parallel.py``; not repeated here.)
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from c3d_asv.experiments.executors import SerialExecutor
from c3d_asv.experiments.run import run_scenario, write_run
from c3d_asv.experiments.scenario import load_scenario
from c3d_asv.experiments.study import StudyConfig, run_study
from c3d_asv.io import atomic_write_json
from c3d_asv.koopman import DeepKoopman, DKRParams, DMDc, EDMDc, TransitionSet
from c3d_asv.koopman.io import load_model

import study_support

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"


def _data(seed: int) -> TransitionSet:
    rng = np.random.default_rng(seed)
    n = 120
    a = rng.uniform(-1, 1, size=(n, 2))
    nu = np.zeros((n + 1, 3))
    for k in range(n):
        nu[k + 1] = 0.9 * nu[k] + 0.1 * np.array([a[k].sum(), 0.2 * a[k, 0], a[k, 0] - a[k, 1]])
    nu += 0.001 * rng.normal(size=nu.shape)
    return TransitionSet.from_trajectory(t=0.1 * np.arange(n + 1), nu=nu, a=a)


def _json_result(path: Path, version: int) -> None:
    atomic_write_json(path, {"version": version, "values": list(range(version * 10))})


# name: (file name, write(path, version), read(path) -> something comparable, serializer to break)
WRITERS = {
    "deep Koopman model": ("m.pt", lambda p, v: DeepKoopman(DKRParams(epochs=1, hidden=(4,), n_lift=2, seed=v))
                           .fit(_data(v)).save(p), lambda p: DeepKoopman.load(p).A, "torch.save"),
    "DMDc model": ("d.npz", lambda p, v: DMDc().fit(_data(v)).save(p), lambda p: load_model(p).A, "np.savez"),
    "EDMDc model": ("e.npz", lambda p, v: EDMDc().fit(_data(v)).save(p), lambda p: load_model(p).A, "np.savez"),
    "transitions npz": ("t.npz", lambda p, v: _data(v).save(p), lambda p: TransitionSet.load(p).nu, "np.savez"),
    "transitions csv": ("t.csv", lambda p, v: _data(v).save(p), lambda p: TransitionSet.load(p).nu, None),
    "JSON result": ("r.json", _json_result, lambda p: json.loads(p.read_text()), None),
}


def _break(monkeypatch, how: str, serializer: str | None) -> None:
    def boom(*args, **kwargs):
        raise OSError("simulated crash")

    if how == "serializer":
        def partial(obj_or_fh, *args, **kwargs):
            fh = obj_or_fh if hasattr(obj_or_fh, "write") else args[0] if args and hasattr(args[0], "write") else None
            if fh is not None:
                fh.write(b"PK\x03\x04 half a file")
            raise OSError("simulated crash half-way")

        module, _, attr = serializer.partition(".")
        monkeypatch.setattr({"torch": torch, "np": np}[module], attr, partial)
    elif how == "fsync":
        monkeypatch.setattr(os, "fsync", boom)
    else:
        monkeypatch.setattr(os, "replace", boom)


CASES = [(w, how) for w in WRITERS for how in ("serializer", "fsync", "rename")
         if not (how == "serializer" and WRITERS[w][3] is None)
         and not (how == "fsync" and w in ("DMDc model", "EDMDc model"))]  # the npz model writer does not fsync


@pytest.mark.parametrize(("writer", "how"), CASES, ids=[f"{w}, crash at {h}" for w, h in CASES])
def test_a_crash_mid_write_leaves_the_old_file_intact(writer, how, tmp_path, monkeypatch):
    name, write, read, serializer = WRITERS[writer]
    path = tmp_path / name
    write(path, 1)
    old_bytes = path.read_bytes()
    old_value = read(path)
    with monkeypatch.context() as m:
        _break(m, how, serializer)
        with pytest.raises(OSError, match="simulated crash"):
            write(path, 2)
    assert path.read_bytes() == old_bytes
    np.testing.assert_equal(read(path), old_value)
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temporary file left behind
    write(path, 2)  # and the next write goes through
    assert path.read_bytes() != old_bytes


def test_a_crash_while_writing_a_run_folder_keeps_the_previous_run(tmp_path, monkeypatch):
    sc = load_scenario("nominal")
    ctl = study_support.StandIn(name="pid", gain=0.2)
    first = run_scenario(sc, ctl, seed=0, duration_s=5.0)
    write_run(first, out_dir=tmp_path, goal=sc.goal)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert set(before) == {"metrics.json", "log.csv", "trajectory.png"}
    second = run_scenario(sc, ctl, seed=1, duration_s=6.0)
    real_replace = os.replace

    def crash_on_metrics(src, dst):
        if Path(dst).name == "metrics.json":
            raise OSError("simulated crash")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_metrics)
    with pytest.raises(OSError):
        write_run(second, out_dir=tmp_path, goal=sc.goal)
    # metrics.json is written last: the folder still describes a finished run (the old one)
    assert (tmp_path / "metrics.json").read_bytes() == before["metrics.json"]
    assert json.loads((tmp_path / "metrics.json").read_text())["seed"] == 0
    assert not list(tmp_path.glob(".*.tmp"))


def test_sigkill_during_a_save_leaves_the_old_file_intact(tmp_path):
    path = tmp_path / "data.npz"
    _data(1).save(path)
    old = path.read_bytes()
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        sys.path.insert(0, {str(HERE)!r})
        from test_reliability_interrupt import _data

        def slow(fh, **arrays):
            fh.write(b"PK\\x03\\x04 first part of a new file")
            fh.flush()
            print("writing", flush=True)
            time.sleep(60)

        np.savez = slow
        _data(2).save({str(path)!r})
    """)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(SRC), env.get("PYTHONPATH", "")])
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == b"writing", proc.stderr.read().decode()
        assert list(tmp_path.glob(".data.npz.*.tmp"))  # the new content is going to a temporary file
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    assert path.read_bytes() == old
    np.testing.assert_array_equal(TransitionSet.load(path).nu, _data(1).nu)


def _config(**kw) -> StudyConfig:
    base = dict(tests=("motor",), controllers=("pid", "c3d"), seeds=(0, 1, 2), duration_s=10.0,
                controller_factory=study_support.FACTORY, quick=True)
    base.update(kw)
    return StudyConfig(**base)


def test_a_damaged_stored_run_is_recomputed_and_nothing_else(tmp_path):
    first = run_study(_config(), out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    assert first.computed == 6 and not first.failures
    stored = sorted(tmp_path.glob("runs/**/metrics.json"))
    assert len(stored) == 6
    damaged = stored[2]
    text = damaged.read_text()
    damaged.write_text(text[: len(text) // 2])  # as a non-atomic writer killed mid-write would leave it
    stale = stored[4].parent / ".metrics.json.x1y2.tmp"  # the leftover of a killed atomic write
    stale.write_text("{")
    stamps = {p: p.stat().st_mtime_ns for p in stored if p != damaged}
    again = run_study(_config(), out_dir=tmp_path, executor=SerialExecutor(), progress=False, report=False)
    assert again.computed == 1 and again.reused == 5 and not again.failures
    assert json.loads(damaged.read_text())["study_key"]
    assert all(p.stat().st_mtime_ns == s for p, s in stamps.items())
    assert not stale.exists()
    assert len(again.runs) == 6


def test_a_crash_while_writing_the_study_results_keeps_the_old_results(tmp_path, monkeypatch):
    run_study(_config(seeds=(0,)), out_dir=tmp_path, executor=SerialExecutor(), progress=False)
    results = tmp_path / "results.json"
    old = results.read_bytes()
    real_replace = os.replace

    def crash_on_results(src, dst):
        if Path(dst).name == "results.json":
            raise OSError("simulated crash")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_results)
    with pytest.raises(OSError, match="simulated crash"):
        run_study(_config(seeds=(0, 1)), out_dir=tmp_path, executor=SerialExecutor(), progress=False)
    assert results.read_bytes() == old
    assert len(json.loads(old)["runs"]) == 2
    monkeypatch.setattr(os, "replace", real_replace)
    done = run_study(_config(seeds=(0, 1)), out_dir=tmp_path, executor=SerialExecutor(), progress=False)
    assert done.computed == 0 and done.reused == 4  # the runs themselves were stored before the crash
    assert len(json.loads(results.read_text())["runs"]) == 4


def test_atomic_writes_get_ordinary_file_permissions(tmp_path):
    """An atomically written result is readable as any file the user creates (0o666 less the
    umask), not private to the owner like the temporary file it was written through."""
    import os
    import stat

    path = tmp_path / "r.json"
    atomic_write_json(path, {"a": 1})
    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
