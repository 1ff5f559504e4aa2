"""Executors and interruption: a study killed with SIGKILL resumes without recomputing or
corrupting anything; the process pool (before the kill) and a real Dask cluster give the
serial results.

Runs use the test-only stand-in controllers of ``study_support`` on the real simulator.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from c3d_asv.experiments.executors import DaskExecutor, SerialExecutor
from c3d_asv.experiments.study import StudyConfig, run_study

import study_support

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"


def _config(**kw) -> StudyConfig:
    base = dict(tests=("motor",), controllers=("pid", "c3d"), seeds=tuple(range(8)), duration_s=20.0,
                controller_factory=study_support.FACTORY, quick=True)
    base.update(kw)
    return StudyConfig(**base)


def _comparable(runs):
    drop = {"wall_s"}
    return sorted(({k: v for k, v in r.items() if k not in drop} for r in runs),
                  key=lambda r: (r["test"], r["controller"], r["seed"]))


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return run_study(_config(), out_dir=out, executor=SerialExecutor(), progress=False, report=False)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(SRC), env.get("PYTHONPATH", "")])
    return env


def test_sigkill_mid_study_then_resume_recomputes_nothing_finished(serial, tmp_path):
    out = tmp_path / "study"
    script = textwrap.dedent(f"""
        from c3d_asv.experiments.executors import LocalExecutor
        from c3d_asv.experiments.study import StudyConfig, run_study
        import study_support
        cfg = StudyConfig(tests=("motor",), controllers=("pid", "c3d"), seeds=tuple(range(8)),
                          duration_s=20.0, controller_factory=study_support.FACTORY, quick=True)
        run_study(cfg, out_dir={str(out)!r}, executor=LocalExecutor(jobs=2), progress=False)
    """)
    env = _env()
    env["STANDIN_SLEEP_S"] = "0.002"  # ~0.5 s per run, so the kill lands mid-study
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60.0
    try:
        while len(list(out.glob("runs/**/metrics.json"))) < 4:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the study did not get going"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the parent and its pool workers
        proc.wait(timeout=10)
        proc.stderr.close()
    time.sleep(0.2)
    finished = {p: (p.stat().st_mtime_ns, p.stat().st_ino) for p in out.glob("runs/**/metrics.json")}
    assert 4 <= len(finished) < 16
    for p in finished:  # nothing half-written: every stored run is complete JSON
        assert json.loads(p.read_text())["study_key"]
    assert not (out / "results.json").exists()

    again = run_study(_config(), out_dir=out, executor=SerialExecutor(), progress=False)
    assert again.reused == len(finished)
    assert again.computed == 16 - len(finished) and not again.failures
    for p, stamp in finished.items():
        assert (p.stat().st_mtime_ns, p.stat().st_ino) == stamp  # not rewritten
    assert not list(out.glob("runs/**/.*.tmp"))  # leftovers of the killed writes are gone
    res = json.loads((out / "results.json").read_text())
    assert len(res["runs"]) == 16 and res["timing"]["reused"] == len(finished)
    resumed = next(g for g in res["goals"] if "whole default study" in g["goal"])
    assert resumed["pass"] is None
    # runs done by the pool before the kill and by this process after it: the serial results
    assert _comparable(again.runs) == _comparable(serial.runs)


def test_dask_local_cluster_gives_the_serial_results(serial, tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setenv("PYTHONPATH", _env()["PYTHONPATH"])  # workers import the stand-ins
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        ex = DaskExecutor(scheduler=cluster.scheduler_address)
        got = run_study(_config(), out_dir=tmp_path, executor=ex, progress=False, report=False)
        assert ex.workers == 2
    assert got.computed == 16 and not got.failures
    assert _comparable(got.runs) == _comparable(serial.runs)
    # written by this process from what the workers returned
    assert len(list(tmp_path.glob("runs/**/metrics.json"))) == 16
    assert len(list(tmp_path.glob("runs/**/log.csv"))) == 2  # seed 0 of each controller
