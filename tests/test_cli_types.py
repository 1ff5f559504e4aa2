"""The command line's value types: what they accept, and that every sub-command refuses a bad
value in one line with exit code 2 (argparse), naming the option and the allowed range."""

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from c3d_asv import cli_types as ct
from c3d_asv.cli import main

SRC = Path(__file__).resolve().parent.parent / "src"


@pytest.mark.parametrize("fn, text, value", [
    (ct.positive_float, "0.25", 0.25), (ct.positive_float, "1e3", 1000.0),
    (ct.nonnegative_float, "0", 0.0), (ct.positive_int, "3", 3), (ct.nonnegative_int, "0", 0),
    (ct.seed, "4294967295", 2**32 - 1), (ct.seed_list, "3, 1,,2", (3, 1, 2)),
    (ct.positive_int_list, "1,10", (1, 10)), (ct.names, "a, b", ("a", "b")),
])
def test_accepted_values(fn, text, value):
    assert fn(text) == value


@pytest.mark.parametrize("fn, text, says", [
    (ct.positive_float, "0", "> 0"), (ct.positive_float, "-1", "> 0"), (ct.positive_float, "inf", "finite"),
    (ct.positive_float, "nan", "finite"), (ct.positive_float, "x", "not a number"),
    (ct.nonnegative_float, "-0.1", ">= 0"), (ct.positive_int, "0", ">= 1"), (ct.positive_int, "1.5", "whole"),
    (ct.nonnegative_int, "-1", ">= 0"), (ct.seed, "4294967296", "[0, 2^32)"), (ct.seed, "-1", "[0, 2^32)"),
    (ct.seed_list, "1,x", "whole"), (ct.positive_int_list, " , ", "at least one"),
    (ct.positive_int_list, "1,0", ">= 1"), (ct.names, ",", "at least one"),
])
def test_refused_values_say_why(fn, text, says):
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        fn(text)
    assert says in str(exc.value)


@pytest.mark.parametrize("argv, option", [
    (["run", "nominal", "--seed", "-1"], "--seed"),
    (["reproduce", "--jobs", "0"], "--jobs"),
    (["train", "--epochs", "-2"], "--epochs"),
    (["evaluate", "--horizons", "0"], "--horizons"),
    (["ros", "backseat", "--timeout", "nan"], "--timeout"),
    (["ros", "frontseat", "nominal", "--speed", "0"], "--speed"),
])
def test_every_command_refuses_a_bad_number_in_one_line(argv, option, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert f"argument {option}:" in err[-1] and "Traceback" not in "\n".join(err)


def _one_line(capsys, prog: str, *needles: str) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"{prog}: error: ") and "Traceback" not in err[0], err
    for needle in needles:
        assert needle in err[0], err
    return err[0]


@pytest.mark.parametrize("argv, prog, option", [
    (["reproduce", "--seeds", "0"], "c3d reproduce", "--seeds"),
    (["reproduce", "--jobs", "0"], "c3d reproduce", "--jobs"),
    (["run", "nominal", "--controller", "pid", "--seed", "-1", "--out", "o"], "c3d run", "--seed"),
    (["run", "nominal", "--controller", "pid", "--part", "bogus", "--out", "o"], "c3d run", "--part bogus"),
    (["run", "nominal", "--controller", "pid", "--duration", "nan", "--out", "o"], "c3d run", "--duration"),
    (["run", "nominal", "--out", "o"], "c3d run", "--controller"),
    (["scenarios", "show"], "c3d scenarios show", "name"),
    (["ros", "backseat", "--controller", "pid", "--rate", "0"], "c3d ros backseat", "--rate"),
    (["bogus"], "c3d", "invalid choice"),
])
def test_a_bad_command_line_is_one_line_without_the_usage_block(argv, prog, option, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    _one_line(capsys, prog, option)
    assert not (tmp_path / "o").exists()


def test_help_still_prints_the_usage(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--help"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("usage: c3d run")


def test_the_ros_entry_point_prints_one_line_too():
    """``python -m c3d_asv.ros`` has its own parser: the same one-line errors."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-m", "c3d_asv.ros", "backseat", "--controller", "pid", "--rate", "0"],
                          capture_output=True, text=True, env=env, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("c3d ros backseat: error: argument --rate:")


@pytest.mark.parametrize("argv, option, allowed", [
    (["run", "nominal", "--controller", "pid", "--duration", "1e9", "--out", "o"], "--duration", "(0, 86400]"),
    (["reproduce", "--duration", "86400.5"], "--duration", "(0, 86400]"),
    (["fleet", "f.toml", "--controller", "pid", "--duration", "1e9", "--out", "o"], "--duration", "(0, 86400]"),
    (["collect", "nominal", "--duration", "1e9", "--out", "d.npz"], "--duration", "(0, 86400]"),
    (["identify", "nominal", "--duration", "1e9"], "--duration", "(0, 86400]"),
    (["ros", "frontseat", "nominal", "--duration", "1e9"], "--duration", "(0, 86400]"),
    (["reproduce", "--seeds", "99999999999"], "--seeds", "[1, 10000]"),
    (["tune", "nominal", "--part", "outer", "--seeds", "99999999999"], "--seeds", "[0, 10000]"),
    (["tune", "nominal", "--part", "outer", "--holdout", "10001"], "--holdout", "[0, 10000]"),
    (["collect", "nominal", "--duration", "20", "--std", "1e300", "--out", "d.npz"], "--std", "(0, 2]"),
    (["tune", "nominal", "--part", "outer", "--passes", "5000"], "--passes", "[1, 1000]"),
    (["train", "d.npz", "--out", "m.pt", "--epochs", "1000000"], "--epochs", "[0, 100000]"),
    (["train", "d.npz", "--out", "m.pt", "--input-delay-steps", "1000000000"], "--input-delay-steps", "[0, 50]"),
    (["ros", "backseat", "--controller", "pid", "--rate", "1e9"], "--rate", "(0, 1000]"),
    (["ros", "fleet", "f.toml", "--rate", "0"], "--rate", "(0, 1000]"),
])
def test_absurd_sizes_are_refused_naming_the_option_and_the_range(argv, option, allowed, capsys, tmp_path,
                                                                  monkeypatch):
    """Sizes that would exhaust memory or run for years are refused before anything runs."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    _one_line(capsys, f"c3d {' '.join(argv[:2]) if argv[0] == 'ros' else argv[0]}", f"argument {option}:", allowed)
    assert list(tmp_path.iterdir()) == []


def test_bounds_are_inclusive():
    assert ct.duration("86400") == 86400.0 and ct.seed_count("10000") == 10000
    assert ct.nonnegative_seed_count("0") == 0 and ct.excitation_std("2") == 2.0
    assert ct.pass_count("1000") == 1000 and ct.epoch_count("0") == 0 and ct.delay_steps("50") == 50
    assert ct.rate_hz("1000") == 1000.0


# The outputs every command writes, as (argv before the path, option, folder or file).
_OUTPUTS = [
    (["run", "nominal", "--controller", "pid", "--out"], "--out", "folder"),
    (["reproduce", "--quick", "--out"], "--out", "folder"),
    (["fleet", "f.toml", "--controller", "pid", "--out"], "--out", "folder"),
    (["train", "d.npz", "--out"], "--out", "file"),
    (["collect", "nominal", "--duration", "5", "--out"], "--out", "file"),
    (["identify", "nominal", "--plot"], "--plot", "file"),
    (["evaluate", "m.pt", "d.npz", "--plot"], "--plot", "file"),
    (["tune", "nominal", "--part", "outer", "--out"], "--out", "file"),
]


@pytest.mark.parametrize("argv, option, kind", _OUTPUTS)
@pytest.mark.parametrize("where", ["existing", "under a file", "/proc"])
def test_an_unusable_output_path_is_refused_before_anything_runs(argv, option, kind, where, capsys, tmp_path,
                                                                 monkeypatch):
    """An output that is a file where a folder is wanted (or a folder where a file is), lies
    under a file, or cannot be written at all: one line naming the option, the path and why;
    what was there is unchanged."""
    monkeypatch.chdir(tmp_path)
    keep = tmp_path / "keep.png"
    keep.write_bytes(b"earlier results")
    (tmp_path / "keep_dir").mkdir()
    if where == "existing":
        path = "keep.png" if kind == "folder" else "keep_dir"
    elif where == "under a file":
        path = "keep.png/x.png"
    else:
        if not Path("/proc/self").is_dir():
            pytest.skip("no /proc")
        path = "/proc/c3d_out.png"
    with pytest.raises(SystemExit) as exc:
        main([*argv, path])
    assert exc.value.code == 2
    _one_line(capsys, f"c3d {argv[0]}", f"argument {option}: {path}:")
    assert keep.read_bytes() == b"earlier results" and sorted(p.name for p in tmp_path.iterdir()) == [
        "keep.png", "keep_dir"] and list((tmp_path / "keep_dir").iterdir()) == []


def test_an_output_that_can_be_made_is_accepted_and_not_made_yet(tmp_path):
    assert ct.output_folder(str(tmp_path / "a" / "b")) == tmp_path / "a" / "b"
    assert ct.output_file(str(tmp_path / "new.png")) == tmp_path / "new.png"
    assert list(tmp_path.iterdir()) == []  # checked, nothing created


FLEET = Path(__file__).resolve().parent.parent / "docs" / "examples" / "fleets" / "crossing.toml"


@pytest.mark.parametrize("scenario, log, says", [
    ("nominal", "keep.png/run.npz", "cannot be created"),          # under a file
    ("nominal", "keep_dir.npz", "is a folder, not a file"),
    (str(FLEET), "keep.png", "exists and is not a folder"),        # a fleet writes NAME.npz in a folder
    (str(FLEET), "keep.png/logs", "cannot be created"),
])
def test_the_frontseat_log_is_checked_before_the_node_starts(scenario, log, says, capsys, tmp_path, monkeypatch):
    """``c3d ros frontseat --log`` is written when the run ends: an unusable path is one line
    before the node contacts a ROS master (before, the whole run was lost at its end)."""
    monkeypatch.chdir(tmp_path)
    Path("keep.png").write_bytes(b"earlier results")
    Path("keep_dir.npz").mkdir()
    code = main(["ros", "frontseat", scenario, "--log", log, "--master-timeout", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith(f"c3d: error: --log: {log}: ") and says in err[0]
    assert Path("keep.png").read_bytes() == b"earlier results" and sorted(os.listdir()) == ["keep.png", "keep_dir.npz"]


@pytest.mark.parametrize("node", [["frontseat", "nominal"], ["backseat", "--controller", "pid", "--scenario", "nominal"]])
def test_vessel_without_a_fleet_file_says_so(node, capsys):
    """``--vessel`` with a built-in scenario said ``nominal: cannot read (FileNotFoundError)``."""
    code = main(["ros", *node, "--vessel", "alpha", "--master-timeout", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--vessel alpha: nominal is not a fleet file" in err[0]
