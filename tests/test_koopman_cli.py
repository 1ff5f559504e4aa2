"""``c3d collect``, ``c3d train``, ``c3d evaluate``, ``c3d identify``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from c3d_asv.cli import main
from c3d_asv.koopman import DeepKoopman, TransitionSet


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def test_collect_train_evaluate(tmp_path, capsys):
    data = tmp_path / "d.npz"
    assert main(["collect", "nominal", "--duration", "40", "--out", str(data), "--seed", "3"]) == 0
    out = _json(capsys)
    assert out["transitions"] == 400
    ts = TransitionSet.load(data)
    assert len(ts) == 400 and ts.dt == pytest.approx(0.1)
    assert np.abs(ts.a).max() <= 1.0 and ts.a.std() > 0.2  # the random walk, not a constant
    test_csv = tmp_path / "t.csv"
    assert main(["collect", "nominal", "--duration", "20", "--out", str(test_csv), "--seed", "4"]) == 0
    capsys.readouterr()

    model = tmp_path / "m.pt"
    assert main(["train", str(data), "--out", str(model), "--epochs", "10"]) == 0
    summary = _json(capsys)
    assert summary["epochs_run"] <= 10 and summary["r"] == DeepKoopman().r
    assert DeepKoopman.load(model).A.shape == (summary["r"], summary["r"])

    plot = tmp_path / "p.png"
    assert main(["evaluate", str(model), str(test_csv), "--plot", str(plot), "--json"]) == 0
    rep = _json(capsys)
    assert set(rep["horizons"]) == {"1", "10", "50", "100"}
    assert rep["horizons"]["1"]["rmse"] < rep["horizons"]["10"]["rmse"]
    assert plot.read_bytes()[:4] == b"\x89PNG"

    lin = tmp_path / "e.npz"
    assert main(["train", str(data), "--out", str(lin), "--model", "edmdc"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(lin), str(test_csv), "--horizons", "1,10", "--json"]) == 0
    assert set(_json(capsys)["horizons"]) == {"1", "10"}


def test_train_hammerstein_with_delay_and_evaluate(tmp_path, capsys):
    data, test_csv = tmp_path / "d.npz", tmp_path / "t.csv"
    assert main(["collect", "nominal", "--duration", "40", "--out", str(data), "--seed", "5"]) == 0
    assert main(["collect", "nominal", "--duration", "20", "--out", str(test_csv), "--seed", "6"]) == 0
    capsys.readouterr()
    model = tmp_path / "h.pt"
    assert main(["train", str(data), "--out", str(model), "--epochs", "10", "--input-map", "monotone",
                 "--input-delay-steps", "4"]) == 0
    assert _json(capsys)["r"] == DeepKoopman().r + 8
    loaded = DeepKoopman.load(model)
    assert loaded.params.input_map == "monotone" and loaded.input_delay_steps == 4
    plot = tmp_path / "h.png"
    assert main(["evaluate", str(model), str(test_csv), "--plot", str(plot), "--json"]) == 0
    assert _json(capsys)["horizons"]["1"]["rmse"] > 0 and plot.read_bytes()[:4] == b"\x89PNG"
    assert main(["train", str(data), "--out", str(tmp_path / "x.npz"), "--model", "dmdc",
                 "--input-map", "monotone"]) == 2
    assert "DKR only" in capsys.readouterr().err


def test_user_errors_exit_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("nope\n")
    assert main(["train", str(bad), "--out", str(tmp_path / "m.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.csv" in err[0] and "header" in err[0]
    assert main(["evaluate", str(bad), str(bad)]) == 2
    assert "not a model file" in capsys.readouterr().err
    assert main(["collect", "nominal", "--duration", "5", "--out", str(tmp_path / "x.txt")]) == 2
    assert "suffix" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "m.pt")]) == 2
    assert "exactly one of DATA or --from-bag" in capsys.readouterr().err


def test_identify_reports_the_delay(tmp_path, capsys):
    assert main(["identify", "nominal", "--duration", "25", "--plot", str(tmp_path / "s.png")]) == 0
    out = _json(capsys)
    assert abs(out["fit"]["delay_s"] - 0.4) <= 0.1
    assert out["random_walk"]["bandwidth_hz"] >= out["fit"]["pole_slow_hz"]  # covers the vessel pole
    assert (tmp_path / "s.png").is_file()
