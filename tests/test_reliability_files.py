"""Bad data files, bags and model files get a clear error that names the file; nothing runs.

Every case goes through the library (``DataError`` / ``ModelFileError``) and through the
``c3d`` command (exit code 2, one line on stderr naming the file, no traceback, no output
file written). A model file that is a pickle which would run code when unpickled is refused
and the code does not run (its marker file is never created).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from c3d_asv.cli import main
from c3d_asv.errors import DataError, ModelFileError
from c3d_asv.excitation import RandomWalk, RandomWalkParams
from c3d_asv.koopman import DeepKoopman, DKRParams, DMDc, TransitionSet, collect
from c3d_asv.koopman.io import load_model
from c3d_asv.vessel import Simulator

SRC = Path(__file__).resolve().parent.parent / "src"


class _Payload:
    """Unpickling this object calls ``open(marker, "w")``: it would create the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A real transition set (simulator, random walk), as CSV and NPZ, and models fitted to it."""
    root = tmp_path_factory.mktemp("good")
    cmds = RandomWalk(RandomWalkParams()).generate(n_steps=300, control_dt=0.1, seed=5)
    data = collect(Simulator(), cmds, seed=5)
    dkr = DeepKoopman(DKRParams(epochs=3, hidden=(8,), n_lift=3)).fit(data)
    return {
        "data": data,
        "csv": data.save(root / "good.csv"),
        "npz": data.save(root / "good.npz"),
        "dkr": dkr.save(root / "good.pt"),
        "dmdc": DMDc().fit(data).save(root / "good_dmdc.npz"),
    }


def _one_line_error(capsys, name: str, *, one_line: bool = True) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines and lines[0].startswith("c3d: error:") and name in lines[0] and "Traceback" not in err, err
    if one_line:
        assert len(lines) == 1, err
    return err


# ------------------------------------------------------------------------------ data files
def _csv_lines(good) -> list[str]:
    return good["csv"].read_text().splitlines()


def _truncated_csv(good, path):
    raw = good["csv"].read_bytes()
    lines = raw.split(b"\n")
    cut = sum(len(ln) + 1 for ln in lines[:6]) + len(lines[6]) // 2  # in the middle of line 7
    path.write_bytes(raw[:cut])


def _nan_row_csv(good, path):
    lines = _csv_lines(good)
    fields = lines[4].split(",")
    fields[2] = "nan"
    lines[4] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _inf_command_csv(good, path):
    lines = _csv_lines(good)
    fields = lines[3].split(",")
    fields[4] = "inf"
    lines[3] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _wrong_columns_csv(good, path):
    lines = _csv_lines(good)
    lines[0] = "t,x,y,psi,u,v,r,a_port,a_stbd,episode"
    path.write_text("\n".join(lines) + "\n")


def _missing_column_csv(good, path):
    lines = [",".join(ln.split(",")[:-1]) for ln in _csv_lines(good)]
    path.write_text("\n".join(lines) + "\n")


def _text_in_field_csv(good, path):
    lines = _csv_lines(good)
    fields = lines[2].split(",")
    fields[1] = "0.1O"  # letter O, a typo
    lines[2] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _binary_csv(good, path):
    path.write_bytes(bytes(range(256)) * 4)


def _truncated_npz(good, path):
    raw = good["npz"].read_bytes()
    path.write_bytes(raw[: len(raw) * 2 // 3])


def _nan_npz(good, path):
    d = good["data"]
    nu = np.array(d.nu)
    nu[7, 1] = np.nan
    np.savez(path, t=d.t, nu=nu, a=d.a, nu_next=d.nu_next, episode=d.episode)


def _wrong_shape_npz(good, path):
    d = good["data"]
    np.savez(path, t=d.t, nu=d.nu[:, :2], a=d.a, nu_next=d.nu_next, episode=d.episode)


def _other_format_npz(good, path):
    d = good["data"]
    np.savez(path, t=d.t, nu=d.nu, a=d.a, nu_next=d.nu_next, episode=d.episode, format=np.array("c3d-transitions-9"))


def _empty(good, path):
    path.write_bytes(b"")


def _npz_with(**changes):
    """A writer of the good NPZ with some arrays replaced (``changes``: name -> f(TransitionSet))."""
    def write(good, path):
        d = good["data"]
        arrays = dict(t=d.t, nu=d.nu, a=d.a, nu_next=d.nu_next, episode=d.episode)
        arrays.update({k: f(d) for k, f in changes.items()})
        np.savez(path, **arrays)
    return write


def _huge_episode_csv(good, path):
    lines = good["csv"].read_text().splitlines()
    path.write_text("\n".join(lines[:1] + [ln.rsplit(",", 1)[0] + ",1e30" for ln in lines[1:]]) + "\n")


DATA_CASES = {
    # name: (file name, writer, what the message must say)
    "csv truncated mid-line": ("cut.csv", _truncated_csv, "line 7"),
    "csv empty": ("empty.csv", _empty, "empty file"),
    "csv wrong columns": ("cols.csv", _wrong_columns_csv, "header"),
    "csv missing column": ("nine.csv", _missing_column_csv, "header"),
    "csv NaN row": ("nanrow.csv", _nan_row_csv, "non-finite value in nu at row 3"),
    "csv inf command": ("infcmd.csv", _inf_command_csv, "non-finite value in a at row 2"),
    "csv text in a number": ("typo.csv", _text_in_field_csv, "line 3 has a non-numeric field"),
    "csv binary garbage": ("binary.csv", _binary_csv, "cannot read"),
    "npz truncated": ("cut.npz", _truncated_npz, "not a readable .npz"),
    "npz empty": ("empty.npz", _empty, "not a readable .npz"),
    "npz NaN": ("nan.npz", _nan_npz, "non-finite value in nu at row 7"),
    "npz wrong shape": ("shape.npz", _wrong_shape_npz, "nu must have shape"),
    "npz other format": ("fmt.npz", _other_format_npz, "format"),
    # dtypes numpy would cast without a word (complex with a warning, losing its imaginary part)
    "npz complex velocities": ("cplx.npz", _npz_with(nu=lambda d: d.nu + 1j), "nu must hold real numbers"),
    "npz velocities as text": ("text.npz", _npz_with(nu=lambda d: d.nu.astype(str)), "nu must hold real numbers"),
    "npz boolean commands": ("bool.npz", _npz_with(a=lambda d: d.a > 0), "a must hold real numbers"),
    # episode labels beyond what a float holds exactly were cast to one garbage label (with a warning)
    "npz episode 1e30": ("ep.npz", _npz_with(episode=lambda d: np.full(len(d), 1e30)), "[-2^53, 2^53]"),
    "csv episode 1e30": ("ep.csv", _huge_episode_csv, "[-2^53, 2^53]"),
    # times in other units: milliseconds, or 1e300 times too large (the period overflowed)
    "npz times in ms": ("ms.npz", _npz_with(t=lambda d: d.t * 1000), "control period (median time step) is 100 s"),
    "npz times 1e300": ("huge_t.npz", _npz_with(t=lambda d: d.t * 1e300), "must lie in [0.001, 10] s"),
}


@pytest.mark.parametrize("case", list(DATA_CASES))
def test_bad_data_file_is_a_data_error_naming_the_file(case, good, tmp_path, capsys):
    name, write, message = DATA_CASES[case]
    path = tmp_path / name
    write(good, path)
    with pytest.raises(DataError) as info:
        TransitionSet.load(path)
    assert str(path) in str(info.value) and message in str(info.value)
    assert "\n" not in str(info.value)

    out = tmp_path / "m.pt"
    assert main(["train", str(path), "--out", str(out), "--epochs", "1"]) == 2
    assert message in _one_line_error(capsys, name)
    assert not out.exists()
    assert main(["evaluate", str(good["dkr"]), str(path)]) == 2
    assert message in _one_line_error(capsys, name)


def test_a_file_without_transitions_is_refused_by_train_and_evaluate(good, tmp_path, capsys):
    path = tmp_path / "header_only.csv"
    path.write_text(_csv_lines(good)[0] + "\n")
    assert len(TransitionSet.load(path)) == 0  # a valid, empty set ...
    assert main(["train", str(path), "--out", str(tmp_path / "m.pt")]) == 2  # ... that cannot train
    assert "holds no transitions" in _one_line_error(capsys, "header_only.csv")
    assert main(["evaluate", str(good["dkr"]), str(path)]) == 2
    assert "no segment is long enough" in _one_line_error(capsys, "header_only.csv")


def test_pickled_objects_inside_a_data_file_are_never_unpickled(good, tmp_path, capsys):
    marker = tmp_path / "marker"
    d = good["data"]
    evil = np.empty(len(d), dtype=object)
    evil[:] = [_Payload(marker)] * len(d)
    path = tmp_path / "evil.npz"
    np.savez(path, t=d.t, nu=d.nu, a=d.a, nu_next=d.nu_next, episode=evil)
    with pytest.raises(DataError, match="evil.npz"):
        TransitionSet.load(path)
    assert main(["train", str(path), "--out", str(tmp_path / "m.pt")]) == 2
    _one_line_error(capsys, "evil.npz")
    assert not marker.exists()


# ------------------------------------------------------------------------------ bags
def _write_bag(path: Path, *, n: int = 40) -> Path:
    """A small ROS 1 bag: Odometry states at 10 Hz and both thrust commands."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from c3d_asv.ros.config import Topics

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    topics = Topics()
    base = 2000 * 10**9
    with Writer(path) as w:
        odom = w.add_connection(topics.odom, "nav_msgs/msg/Odometry", typestore=ts)
        left = w.add_connection(topics.left_cmd, "std_msgs/msg/Float32", typestore=ts)
        right = w.add_connection(topics.right_cmd, "std_msgs/msg/Float32", typestore=ts)
        for k in range(n):
            ns = base + k * 100_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            msg = T["nav_msgs/msg/Odometry"](
                header=T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="map"),
                child_frame_id="wamv/base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=0.0),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
                    covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=T["geometry_msgs/msg/Vector3"](x=0.01 * k, y=0.0, z=0.0),
                        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.001 * k)),
                    covariance=np.zeros(36)),
            )
            w.write(odom, ns + 1000, ts.serialize_ros1(msg, "nav_msgs/msg/Odometry"))
            for conn, value in ((left, 0.5 * np.sin(0.3 * k)), (right, 0.5 * np.cos(0.2 * k))):
                w.write(conn, ns + 2_000_000, ts.serialize_ros1(T["std_msgs/msg/Float32"](data=float(value)),
                                                               "std_msgs/msg/Float32"))
    return path


def test_truncated_and_empty_bags_exit_2_with_one_line(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from c3d_asv.ros.bags import transitions_from_bag

    good = _write_bag(tmp_path / "run.bag")
    assert len(transitions_from_bag(good)) > 30  # the uncut bag is fine
    raw = good.read_bytes()
    cases = {"cut.bag": raw[: len(raw) // 2], "head.bag": raw[:64], "empty.bag": b""}
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(DataError, match=name):
            transitions_from_bag(path)
        out = tmp_path / "m.pt"
        assert main(["train", "--from-bag", str(path), "--out", str(out), "--epochs", "1"]) == 2
        assert "bag" in _one_line_error(capsys, name)
        assert not out.exists()
        assert main(["collect", "--from-bag", str(path), "--out", str(tmp_path / "d.npz")]) == 2
        _one_line_error(capsys, name)
        assert not (tmp_path / "d.npz").exists()


# ------------------------------------------------------------------------------ model files
def _payload(good) -> dict:
    return torch.load(good["dkr"], weights_only=True)


def _truncated_model(good, path):
    raw = good["dkr"].read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def _head_model(good, path):
    path.write_bytes(good["dkr"].read_bytes()[:100])


def _wrong_matrix_shape(good, path):
    p = _payload(good)
    p["B"] = p["B"][:, :1]
    torch.save(p, path)


def _wrong_weight_shape(good, path):
    p = _payload(good)
    key = next(k for k in p["state_dict"] if k.endswith("weight"))
    p["state_dict"][key] = p["state_dict"][key][:, :2]
    torch.save(p, path)


def _other_version(good, path):
    p = _payload(good)
    p["format"] = "c3d-dkr-99"
    torch.save(p, path)


def _future_params(good, path):
    p = _payload(good)
    p["params"]["a_setting_from_the_future"] = 1
    torch.save(p, path)


def _missing_entry(good, path):
    p = _payload(good)
    del p["C"]
    torch.save(p, path)


def _nan_matrix(good, path):
    p = _payload(good)
    p["A"][0, 0] = float("nan")
    torch.save(p, path)


def _payload_with(change):
    """A writer of the good DKR file with ``change(payload)`` applied."""
    def write(good, path):
        p = _payload(good)
        change(p)
        torch.save(p, path)
    return write


def _set(key, value):
    return lambda p: p.__setitem__(key, value)


def _set_weight(key, f):
    return lambda p: p["state_dict"].__setitem__(key, f(p["state_dict"][key]))


def _not_a_dict(good, path):
    torch.save([1, 2, 3], path)


def _linear_other_version(good, path):
    with np.load(good["dmdc"], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["format"] = np.array("c3d-linear-99")
    np.savez(path, **arrays)


def _linear_wrong_shape(good, path):
    with np.load(good["dmdc"], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["B"] = arrays["B"][:, :1]
    np.savez(path, **arrays)


MODEL_CASES = {
    "truncated": ("cut.pt", _truncated_model, "truncated or corrupted"),
    "first 100 bytes": ("head.pt", _head_model, "not a model file"),
    "empty": ("empty.pt", _empty, "not a model file"),
    "wrong matrix shape": ("shape.pt", _wrong_matrix_shape, "shape"),
    "wrong weight shape": ("weights.pt", _wrong_weight_shape, "inconsistent"),
    "another version": ("v99.pt", _other_version, "c3d-dkr-99"),
    "unknown parameter": ("future.pt", _future_params, "a_setting_from_the_future"),
    "missing entry": ("noC.pt", _missing_entry, "incomplete"),
    "NaN in A": ("nanA.pt", _nan_matrix, "non-finite"),
    "not a dict": ("list.pt", _not_a_dict, "not a DKR model"),
    # these loaded, then predicted NaN, overflowed (warnings on stderr) or raised a traceback
    "NaN in a network weight": ("nanw.pt", _payload_with(_set_weight("net.0.weight", lambda w: w * float("nan"))),
                                "state_dict.net.0.weight holds non-finite values"),
    "zero normalisation scale": ("scale0.pt", _payload_with(_set_weight("scale", lambda w: w * 0)),
                                 "state_dict.scale must be > 0"),
    "complex A": ("cplxA.pt", _payload_with(lambda p: p.__setitem__("A", p["A"].to(torch.complex64))),
                  "A must hold real numbers"),
    "A times 1e30": ("hugeA.pt", _payload_with(lambda p: p.__setitem__("A", p["A"] * 1e30)), "beyond 1e+09"),
    "history without its losses": ("hist.pt", _payload_with(_set("history", {"best_epoch": 1})),
                                   "incomplete training history"),
    "meta not a table": ("meta.pt", _payload_with(_set("meta", "x")), "meta must be a table"),
    "linear model of another version": ("v99.npz", _linear_other_version, "c3d-linear-99"),
    "linear model wrong shape": ("shape.npz", _linear_wrong_shape, "shape"),
}


@pytest.mark.parametrize("case", list(MODEL_CASES))
def test_bad_model_file_is_a_model_file_error_naming_the_file(case, good, tmp_path, capsys):
    name, write, message = MODEL_CASES[case]
    path = tmp_path / name
    write(good, path)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    assert str(path) in str(info.value) and message in str(info.value)
    assert main(["evaluate", str(path), str(good["csv"])]) == 2
    assert message in _one_line_error(capsys, name, one_line=False)  # one line: see the test below


def _evil_files(marker: Path, tmp_path: Path) -> dict[str, Path]:
    """Model files whose loading would call ``open(marker, "w")`` if they were unpickled."""
    files = {}
    # a torch archive holding the payload among ordinary entries
    p = tmp_path / "evil_archive.pt"
    torch.save({"format": "c3d-dkr-1", "params": {}, "A": _Payload(marker)}, p)
    files["torch archive"] = p
    # a bare pickle (the legacy torch format), with and without the protocol header torch expects
    p = tmp_path / "evil_legacy.pt"
    p.write_bytes(pickle.dumps({"format": "c3d-dkr-1", "A": _Payload(marker)}))
    files["bare pickle"] = p
    # a zip that looks like a torch archive but holds only a malicious data.pkl
    p = tmp_path / "evil_zip.pt"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("evil_zip/data.pkl", pickle.dumps(_Payload(marker)))
        zf.writestr("evil_zip/version", "3\n")
    files["crafted zip"] = p
    # a linear-model npz whose matrix is an object array
    p = tmp_path / "evil_linear.npz"
    obj = np.empty(1, dtype=object)
    obj[0] = _Payload(marker)
    np.savez(p, format=np.array("c3d-linear-1"), kind=np.array("dmdc"), A=obj)
    files["npz object array"] = p
    return files


def test_a_model_pickle_that_would_run_code_is_refused_and_nothing_runs(tmp_path, good, capsys):
    marker = tmp_path / "marker"
    # the payload really runs code when unpickled without protection:
    pickle.loads(pickle.dumps(_Payload(marker))).close()
    assert marker.exists()
    marker.unlink()
    for what, path in _evil_files(marker, tmp_path).items():
        with pytest.raises(ModelFileError, match=path.name) as info:
            load_model(path)
        if what in ("torch archive", "crafted zip"):  # readable archives whose pickle is refused
            assert "refused" in str(info.value) and "could run code" in str(info.value)
        if path.suffix == ".pt":
            with pytest.raises(ModelFileError, match=path.name):
                DeepKoopman.load(path)
        assert main(["evaluate", str(path), str(good["csv"])]) == 2, what
        _one_line_error(capsys, path.name, one_line=False)  # one line: see the test below
        assert not marker.exists(), f"{what}: unpickling ran code"


# The messages stay on one line even when torch's own exception text spans many (it also
# advises re-running torch.load with weights_only=False, which must never be done with such a
# file; the ModelFileError does not repeat that).
ONE_LINE_CASES = [pytest.param(("model", c), id=c) for c in MODEL_CASES]
ONE_LINE_CASES += [pytest.param(("evil", w), id=f"pickle as {w}")
                   for w in ("torch archive", "bare pickle", "crafted zip", "npz object array")]


@pytest.mark.parametrize("case", ONE_LINE_CASES)
def test_model_file_errors_are_one_line(case, good, tmp_path, capsys):
    group, which = case
    if group == "model":
        name, write, _ = MODEL_CASES[which]
        path = tmp_path / name
        write(good, path)
    else:
        path = _evil_files(tmp_path / "marker", tmp_path)[which]
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    assert "\n" not in str(info.value) and "\x1b" not in str(info.value), str(info.value)
    assert "weights_only" not in str(info.value)  # never advise loading it unsafely
    assert main(["evaluate", str(path), str(good["csv"])]) == 2
    _one_line_error(capsys, path.name)


def test_a_malicious_or_corrupt_cache_entry_is_rebuilt_not_executed(tmp_path):
    from c3d_asv.control.supervisor import NominalTraining, nominal_model, training_key
    from c3d_asv.vessel import wamv16

    training = NominalTraining(duration_s=30.0, seed=1, dkr=DKRParams(epochs=2, hidden=(8,), n_lift=3))
    model, _ = nominal_model(vessel=wamv16(), training=training, cache_dir=tmp_path)
    key = training_key(vessel=wamv16(), training=training, control_dt=0.1, physics_dt=0.01)
    entry = tmp_path / f"nominal-{key}.dkr"
    assert entry.is_file()
    marker = tmp_path / "marker"
    for content in (pickle.dumps(_Payload(marker)), entry.read_bytes()[:200]):
        entry.write_bytes(content)
        again, _ = nominal_model(vessel=wamv16(), training=training, cache_dir=tmp_path)
        assert not marker.exists()
        np.testing.assert_array_equal(again.A, model.A)  # rebuilt deterministically
        assert DeepKoopman.load(entry).A.shape == model.A.shape  # and the cache is sound again


# ------------------------------------------------------------------------------ output files
def test_an_os_error_while_writing_is_one_line_naming_the_file(tmp_path, capsys, monkeypatch):
    """The output paths are checked before a command starts; what still fails on writing (a full
    disk) reaches ``c3d``'s main as an OSError: one line naming the file, exit code 2, and the
    earlier file is kept (the writes are atomic)."""
    import errno

    out = tmp_path / "d.npz"
    out.write_bytes(b"earlier")

    def full_disk(self, path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(TransitionSet, "save", full_disk)
    assert main(["collect", "nominal", "--duration", "3", "--out", str(out)]) == 2
    assert _one_line_error(capsys, "d.npz").strip() == f"c3d: error: {out}: No space left on device"
    assert out.read_bytes() == b"earlier"


# ------------------------------------------------------------------------------ a real process
def test_the_c3d_process_prints_one_line_and_exits_2(good, tmp_path):
    """Through a real ``python -m c3d_asv.cli`` process: no traceback reaches the user."""
    bad = tmp_path / "bad.csv"
    _truncated_csv(good, bad)
    marker = tmp_path / "marker"
    evil = _evil_files(marker, tmp_path)["torch archive"]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
    crafted = _evil_files(marker, tmp_path)["crafted zip"]  # a foreign pickle protocol: torch would warn
    for argv, name in ((["train", str(bad), "--out", str(tmp_path / "m.pt")], "bad.csv"),
                       (["evaluate", str(evil), str(good["csv"])], evil.name),
                       (["evaluate", str(crafted), str(good["csv"])], crafted.name)):
        proc = subprocess.run([sys.executable, "-m", "c3d_asv.cli", *argv], capture_output=True, text=True,
                              env=env, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("c3d: error:") and name in lines[0], proc.stderr
        assert proc.stdout == ""
    assert not marker.exists() and not (tmp_path / "m.pt").exists()



def test_evaluate_refuses_data_of_another_control_period_than_the_dkr_learnt(good, tmp_path, capsys):
    """A DKR predicts one control period ahead; on data at twice the period its errors meant
    nothing, and ``c3d evaluate`` printed them without a word."""
    d = good["data"]
    slow = TransitionSet(t=d.t * 2, nu=d.nu, a=d.a, nu_next=d.nu_next, episode=d.episode).save(tmp_path / "slow.npz")
    assert main(["evaluate", str(good["dkr"]), str(slow)]) == 2
    assert "control period 0.2 s" in _one_line_error(capsys, "slow.npz")
    assert main(["evaluate", str(good["dkr"]), str(good["npz"]), "--json"]) == 0
