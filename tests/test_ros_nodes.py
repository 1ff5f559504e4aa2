"""The ROS nodes against a real ROS 1 master (``make test`` installs Debian's ROS 1 packages).

Each run starts its own ``rosmaster`` on a free loopback port (ROS_HOME / ROS_LOG_DIR in a
temporary folder) and the frontseat, the backseat and ``rosbag record`` as separate processes,
under simulated time (``/clock`` from the frontseat, accelerated 8x) or on the wall clock. Every process is stopped
at teardown (SIGINT, then SIGKILL). Without ROS these tests fail with the install hint.

Runs (module fixtures, each used by several tests):

- *station*: nominal scenario, seed 3, 60 s, backseat in ``event`` mode with the cascade on
  the true model; compared with the same controller and seed run in-process, and the bag of
  the run is turned into a training set.
- *failsafe*: nominal scenario with a 2 s sensor drop-out (no state messages) at 20 s and a
  1 s NaN fault at 32 s, backseat in ``timer`` mode (the default), and a manual retrain
  published on ``/c3d/retrain`` at 10 s.
- *gps_imu*: as *station* for 40 s, the backseat on ``--state-source gps_imu`` (the frontseat
  also publishes a GPS fix, a GPS velocity and an IMU).
- *c3d*: the C3D supervisor (``event`` mode) on a vessel changed from t = 0 (motor_rudder's
  changes at t = 0), a manual retrain at 1 s; the run ends at the retrain decision.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from c3d_asv.control.base import Event
from c3d_asv.ros.runtime import HINT, ros_available

pytestmark = pytest.mark.ros

HERE = Path(__file__).resolve().parent
SPEED = 8.0
SEED = 3
STATION_S = 60.0
FAILSAFE_S = 14.0  # wall-clock seconds
DROPOUT = (6.0, 2.0)  # start, duration, s
NAN = (10.0, 2.0)
RETRAIN_AT_S = 3.0
C3D_S = 400.0  # at most; the run ends at the retrain decision
C3D_RETRAIN_AT_S = 1.0
GPS_S = 50.0  # the approach along the goal line arrives after about 30 s
GPS_DATUM = (47.6, -122.3)  # not the frontseat's default, so both sides must use the one given
TOPICS = {
    "odom": "/wamv/sensors/position/p3d_wamv",
    "left": "/wamv/thrusters/left_thrust_cmd",
    "right": "/wamv/thrusters/right_thrust_cmd",
    "status": "/c3d/status",
}


def _require_ros() -> None:
    if not ros_available() or shutil.which("rosmaster") is None or shutil.which("rosbag") is None:
        pytest.fail(HINT, pytrace=False)


# ---------------------------------------------------------------------------------- controllers
# Built by the backseat process from "test_ros_nodes:<name>" (this folder is put on PYTHONPATH).


def oracle_nominal(name: str = "oracle", *, scenario=None, plant=None, seed: int = 0, quick: bool = False):
    """The cascade on the true model of the nominal vessel (the scenario has no changes); a
    factory with the signature the backseat calls (its arguments unused)."""
    from c3d_asv.control.oracle import OracleController
    from c3d_asv.experiments.scenario import load_scenario

    return OracleController(plant=load_scenario("nominal").make_plant())


class VersionedOracle:
    """The oracle with a model version that ``trigger_retrain`` advances (records the C3D events)."""

    def __init__(self, name: str = "versioned-oracle", *, scenario=None, plant=None, seed: int = 0,
                 quick: bool = False) -> None:
        self.inner = oracle_nominal()
        self.name = "versioned-oracle"
        self.events: list[Event] = []
        self.version = 1
        self._t = 0.0

    def reset(self, *, goal) -> None:
        self.inner.reset(goal=goal)

    def command(self, obs):
        self._t = float(obs.t)
        return self.inner.command(obs)

    def status(self) -> dict:
        return {**self.inner.status(), "model_version": self.version, "supervisor_state": "nominal"}

    def trigger_retrain(self, *, reason: str) -> None:
        self.events.append(Event(self._t, "manual_trigger", {"reason": reason}))
        self.version += 1
        self.events.append(Event(self._t, "model_swap", {"version": self.version}))

    def install_model(self, model, *, reason: str) -> bool:
        """Records the model it is given (the oracle keeps its own)."""
        self.events.append(Event(self._t, "model_installed", {"reason": reason, "kind": type(model).__name__,
                                                              "lifted_dim": int(model.A.shape[0])}))
        return True


# ---------------------------------------------------------------------------------- harness


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _read_bag(path: Path) -> dict:
    """Topic -> list of (bag time, message) with rosbags (no ROS needed).

    Times are in s from the stamp of the first state (simulated time 0 of the frontseat).
    """
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    raw_msgs: dict[str, list] = {}
    with Reader(path) as reader:
        for conn, bag_ns, raw in reader.messages():
            raw_msgs.setdefault(conn.topic, []).append((bag_ns, store.deserialize_ros1(raw, conn.msgtype)))
    origin = min(_stamp_ns(m) for _, m in raw_msgs[TOPICS["odom"]])
    out = {topic: [((ns - origin) * 1e-9, m) for ns, m in rows] for topic, rows in raw_msgs.items()}
    out["origin_ns"] = origin
    return out


def _run_stack(work: Path, *, scenario: str, duration_s: float, controller: str, mode: str,
               retrain_at_s: float | None = None, until_event: str | None = None,
               model_paths: tuple[str, ...] = (),
               backseat_scenario: str = "nominal", speed: float | None = SPEED,
               backseat_args: tuple[str, ...] = (), frontseat_args: tuple[str, ...] = ()) -> dict:
    """Run master, recorder, backseat, frontseat (and the retrain button); return log, bag, pids.

    ``model_paths``: published on ``/c3d/model`` one after the other, from 0.5 s after the retrain.

    With ``until_event`` the run ends (SIGINT to the frontseat) as soon as the backseat's status
    counts that controller event, at the latest after ``duration_s`` simulated seconds.
    ``speed=None`` runs on the wall clock (no simulated time), as on a boat.
    """
    sim = ["--sim-time"] if speed is not None else []
    from c3d_asv.ros.testing import RosMaster, ros_node_argv

    work.mkdir(parents=True, exist_ok=True)
    bag = work / "run.bag"
    log = work / "frontseat.npz"
    env = {"PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
    pids: list[int] = []
    with RosMaster(workdir=work) as master:
        if speed is not None:
            master.set_param("/use_sim_time", True)
        recorder = master.spawn(["rosbag", "record", "-O", str(bag), "/clock", *TOPICS.values()], name="rosbag")
        master.wait_for(subscribed=[TOPICS["odom"], TOPICS["left"], TOPICS["status"]], by=recorder, timeout_s=30)
        # the gate's margins are in simulated seconds: 0.5 s of the wall clock, as on a boat (the
        # /clock and the states reach the backseat on separate threads, which this machine may
        # hold for tens of milliseconds)
        margins = ["--timeout", str(0.5 * speed), "--max-future", str(0.5 * speed)] if speed is not None else []
        backseat = master.spawn(ros_node_argv("backseat", "--controller", controller, "--scenario", backseat_scenario,
                                         *sim, "--mode", mode, *margins, *backseat_args), name="backseat",
                                extra_env=env)
        # the recorder must be connected to the backseat's outputs before the run starts
        master.wait_for_connections(node="/c3d_backseat", topics=[TOPICS["left"], TOPICS["right"], TOPICS["status"]],
                                    timeout_s=60, by=backseat)
        helper = None
        if retrain_at_s is not None:
            code = textwrap.dedent(f"""
                import json, threading, time, rospy
                from nav_msgs.msg import Odometry
                from std_msgs.msg import Empty, String
                done = threading.Event()
                stamps = []
                def on_status(msg):
                    if {until_event!r} and json.loads(msg.data)["event_counts"].get({until_event!r}):
                        done.set()
                def on_state(msg):
                    stamps.append(msg.header.stamp.to_sec())
                rospy.init_node("retrain_button")
                pub = rospy.Publisher("/c3d/retrain", Empty, queue_size=1)
                model_pub = rospy.Publisher("/c3d/model", String, queue_size=5)
                model_paths = {list(model_paths)!r}
                rospy.Subscriber("/c3d/status", String, on_status)
                rospy.Subscriber("{TOPICS['odom']}", Odometry, on_state)
                deadline = time.monotonic() + 90
                while (pub.get_num_connections() < 1 or (model_paths and model_pub.get_num_connections() < 1)) \\
                        and time.monotonic() < deadline:
                    time.sleep(0.02)
                while not (stamps and stamps[-1] - stamps[0] >= {retrain_at_s} - 1e-6) and time.monotonic() < deadline:
                    time.sleep(0.005)  # the frontseat's time: from its first state
                pub.publish(Empty())
                for path in model_paths:
                    time.sleep(0.5)
                    model_pub.publish(String(path))
                if {until_event!r}:
                    done.wait(timeout=90)
                time.sleep(0.5)
            """)
            helper = master.spawn([sys.executable, "-c", code], name="retrain_button")
        frontseat = master.spawn(
            ros_node_argv("frontseat", scenario, "--seed", str(SEED), *sim, "--speed", str(speed or 1.0),
                     "--duration", str(duration_s), "--wait-for-backseat", "60",
                     "--min-subscribers", str(2 + (helper is not None)),
                     "--log", str(log), *frontseat_args),
            name="frontseat")
        children = [recorder, backseat, frontseat] + ([helper] if helper else [])
        pids += master.pids()
        timeout_s = 60 + 3 * duration_s / (speed or 1.0)
        if until_event is not None:
            helper.wait(timeout_s=timeout_s)
            rc = frontseat.stop()  # interrupted: it writes its log and exits with 130
            expected = (0, 130)
        else:
            rc = frontseat.wait(timeout_s=timeout_s)
            expected = (0,)
        outputs = {c.name: c.output() for c in children}
        assert rc in expected, f"frontseat exited with {rc}: {outputs}"
        if helper is not None:
            helper.wait(timeout_s=10)
    # the master and every child have been stopped (SIGINT, then SIGKILL) by now
    assert bag.is_file(), f"no bag written: {sorted(p.name for p in work.iterdir())}\n{outputs['rosbag']}"
    return {"log": dict(np.load(log)), "bag": bag, "messages": _read_bag(bag), "pids": pids, "outputs": outputs}


@pytest.fixture(scope="module")
def station_run(tmp_path_factory):
    _require_ros()
    return _run_stack(tmp_path_factory.mktemp("station"), scenario="nominal", duration_s=STATION_S,
                      controller="test_ros_nodes:oracle_nominal", mode="event")


@pytest.fixture(scope="module")
def gps_imu_run(tmp_path_factory):
    """As *station* but shorter, the backseat on the GPS fix, GPS velocity and IMU topics."""
    _require_ros()
    return _run_stack(tmp_path_factory.mktemp("gps_imu"), scenario="nominal", duration_s=GPS_S,
                      controller="test_ros_nodes:oracle_nominal", mode="event",
                      backseat_args=("--state-source", "gps_imu", "--datum", *map(str, GPS_DATUM)),
                      frontseat_args=("--publish-gps-imu", "--gps-datum", *map(str, GPS_DATUM)))


@pytest.fixture(scope="module")
def failsafe_run(tmp_path_factory):
    _require_ros()
    from c3d_asv.experiments.scenario import builtin_text

    work = tmp_path_factory.mktemp("failsafe")
    text = builtin_text("nominal") + textwrap.dedent(f"""
        [[faults]]
        kind = "dropout"
        channel = "all"
        start_s = {DROPOUT[0]}
        duration_s = {DROPOUT[1]}

        [[faults]]
        kind = "nan"
        channel = "all"
        start_s = {NAN[0]}
        duration_s = {NAN[1]}
    """)
    path = work / "nominal_faults.toml"
    path.write_text(text)
    model = _small_model_file(work / "boat.pt")
    run = _run_stack(work / "run", scenario=str(path), duration_s=FAILSAFE_S, speed=None,
                     controller="test_ros_nodes:VersionedOracle", mode="timer", retrain_at_s=RETRAIN_AT_S,
                     model_paths=(str(work / "missing.pt"), str(model)))
    return {**run, "model_file": str(model)}


def _small_model_file(path: Path) -> Path:
    """A small deep Koopman model of a toy plant, saved (what ``c3d train`` writes)."""
    from c3d_asv.excitation import RandomWalk
    from c3d_asv.koopman import DeepKoopman, DKRParams, collect
    from c3d_asv.koopman.toys import HammersteinToy

    plant = HammersteinToy()
    data = collect(plant, RandomWalk().generate(n_steps=300, control_dt=plant.control_dt, seed=0), seed=0)
    return DeepKoopman(DKRParams(hidden=(8,), n_lift=2, epochs=20, patience=10, seed=0)).fit(data).save(path)


@pytest.fixture(scope="module")
def c3d_run(tmp_path_factory):
    """The C3D supervisor on a vessel changed from t = 0 (motor_rudder's changes moved to t = 0).

    The manual retrain comes at 1 s, before the detector can have seen enough to raise an
    alarm, so it is the trigger's excitation whose data (all from the changed vessel) retrain the model.
    """
    _require_ros()
    import re

    from c3d_asv.experiments.scenario import builtin_text

    work = tmp_path_factory.mktemp("c3d")
    text = re.sub(r"(?m)^time_s = .*$", "time_s = 0.0", builtin_text("motor_rudder"))
    path = work / "changed_at_0.toml"
    path.write_text(text)
    # the backseat's C3D excites with the paper's random walk (open loop, seeded): its data,
    # and so the accept decision, are the same from run to run (nominal model's held-out error
    # 0.504-0.505, the refit's 0.369-0.376 in four runs). With the default dither on the
    # station-keeping command the data follow the closed loop's timing over ROS: 1.81-2.27
    # against 0.95-1.17 in three runs, and 0.97 against 1.02 (rejected) in one of about eight
    # on a loaded machine, with the code of this change and of the one before it alike.
    backseat = work / "backseat.toml"
    backseat.write_text(builtin_text("nominal") + '\n[controller.supervisor]\nexcitation_mode = "random_walk"\n')
    # event mode: every command answers a fresh state, so the excitation record has no breaks
    # (in timer mode a tick that finds no new state is a break in the supervisor's record)
    return _run_stack(work / "run", scenario=str(path), duration_s=C3D_S, controller="c3d",
                      mode="event", retrain_at_s=C3D_RETRAIN_AT_S, until_event="retrain_done",
                      backseat_scenario=str(backseat), speed=8.0)


def _pairs(messages: dict) -> tuple[np.ndarray, np.ndarray]:
    """(bag time s, (left, right)) of the command pairs, matched in publication order."""
    left = messages.get(TOPICS["left"], [])
    right = messages.get(TOPICS["right"], [])
    n = min(len(left), len(right))
    t = np.array([max(left[i][0], right[i][0]) for i in range(n)])
    a = np.array([(left[i][1].data, right[i][1].data) for i in range(n)])
    return t, a


# ---------------------------------------------------------------------------------- tests


def test_ros_is_installed():
    _require_ros()
    import rospy  # noqa: F401  (the assertion is that this import works)

    assert Path(rospy.__file__).exists()


def _against_in_process(log: dict, ref, *, goal, last_s: float) -> tuple[float, float, float]:
    """Largest distance between the ROS path and the in-process path, m, and the mean distance
    to the goal over the last ``last_s`` seconds of each (ROS, in-process), m."""
    dev = np.hypot(*(log["true_eta"][:, :2] - ref.true_eta[:, :2]).T).max()
    g = np.asarray(goal[:2])
    last = ref.t >= ref.t[-1] - last_s
    err_ros = np.hypot(*(log["true_eta"][last, :2] - g).T).mean()
    err_ref = np.hypot(*(ref.true_eta[last, :2] - g).T).mean()
    return float(dev), float(err_ros), float(err_ref)


def test_station_keeping_over_ros_matches_the_in_process_run(station_run):
    """Same controller, scenario and seed: the path over ROS stays within 0.25 m of the in-process
    path and the station-keeping error (mean distance to the goal over the last 30 s) within 0.1 m.

    The two runs differ only by what ROS adds: Float32 commands (7 significant digits) and a
    command that misses its period under CPU load (the frontseat then holds the previous one).
    """
    from c3d_asv.experiments.run import run_scenario
    from c3d_asv.experiments.scenario import load_scenario

    scn = load_scenario("nominal")
    ref = run_scenario(scn, oracle_nominal(), seed=SEED, duration_s=STATION_S)
    log = station_run["log"]
    assert log["t"].shape == ref.t.shape
    assert np.allclose(log["t"], ref.t)
    late = int((log["command_age_s"][:-1].max(axis=1) > 1e-9).sum())
    dev, err_ros, err_ref = _against_in_process(log, ref, goal=scn.goal, last_s=30.0)
    assert dev <= 0.25, f"path deviates by {dev:.3f} m ({late} steps without a fresh command)"
    assert err_ref < 1.0  # the reference itself keeps station
    assert abs(err_ros - err_ref) <= 0.1, (err_ros, err_ref)


def test_station_keeping_over_ros_on_gps_and_imu(gps_imu_run):
    """The backseat on ``--state-source gps_imu`` (lat/lon projected on the local tangent plane,
    heading and yaw rate from the IMU, body velocity from the GPS velocity) keeps station as the
    in-process run does: path within 0.25 m of it, mean distance to the goal over the last 20 s
    within 0.1 m of the in-process one and below 1.5 m."""
    from c3d_asv.experiments.run import run_scenario
    from c3d_asv.experiments.scenario import load_scenario

    assert "/wamv/sensors/gps/gps/fix + " in gps_imu_run["outputs"]["backseat"]
    scn = load_scenario("nominal")
    ref = run_scenario(scn, oracle_nominal(), seed=SEED, duration_s=GPS_S)
    log = gps_imu_run["log"]
    assert np.allclose(log["t"], ref.t)
    status = [json.loads(m.data) for _, m in gps_imu_run["messages"][TOPICS["status"]]]
    final = status[-1]
    rejected = final["states_rejected"]
    # the fusion itself never yields a bad or out-of-order state; a timing rejection (a stamp
    # ahead of or behind the node's /clock by more than the margin) is this shared machine holding
    # one of the backseat's threads for over 0.5 s of wall time, allowed for 1 % of the states
    assert rejected["non_finite"] == 0 and rejected["out_of_order"] == 0, rejected
    assert rejected["future_stamp"] + rejected["delayed"] <= 0.01 * len(log["t"]), rejected
    assert final["states_accepted"] >= 0.95 * len(log["t"])
    dev, err_ros, err_ref = _against_in_process(log, ref, goal=scn.goal, last_s=20.0)
    assert dev <= 0.25, f"path deviates by {dev:.3f} m"
    assert err_ros < 1.5 and abs(err_ros - err_ref) <= 0.1, (err_ros, err_ref)


def test_recorded_bag_round_trips_into_a_training_set(station_run):
    from c3d_asv.ros.bags import read_states, transitions_from_bag

    log = station_run["log"]
    bag = station_run["bag"]
    n_states = int(log["published"].sum())
    assert n_states == len(log["t"])  # every step published a fresh sample
    states = read_states(bag)
    assert len(states.stamp_ns) == n_states  # the recorder got all of them
    ts = transitions_from_bag(bag, control_dt=0.1)
    k = np.round(ts.t / 0.1).astype(int)
    # Float32 commands carry no stamp: their bag time is the recorder's clock when its callback
    # ran, and the recorder sometimes holds its first callbacks for up to 0.1 s of wall time
    # (measured: every command recorded, the first ones all at 0.8 s, i.e. 8 periods at this
    # speed), so the first periods may have no command yet; from then on, every one
    first = int(k[0])
    assert first <= 12, first
    assert len(ts) == n_states - 1 - first
    assert ts.segments() == [(0, len(ts))]
    assert np.array_equal(k, np.arange(first, n_states - 1))
    assert np.allclose(ts.nu, log["meas_nu"][first:-1], atol=1e-9)
    assert np.allclose(ts.nu_next, log["meas_nu"][first + 1:], atol=1e-9)
    # the command of each period is the one the frontseat applied (Float32), up to a few periods
    # whose command arrived in the wall-clock window of the next one
    applied = log["commands"]
    agree = np.abs(ts.a - applied[first:-1]).max(axis=1) <= 1e-6
    assert agree.mean() >= 0.85, f"{(~agree).sum()} of {len(agree)} commands differ"


def _state_times(msgs) -> tuple[np.ndarray, np.ndarray]:
    """(stamp s from the first state, finite?) of every state message in the bag."""
    rows = msgs[TOPICS["odom"]]
    t = np.array([(_stamp_ns(m) - msgs["origin_ns"]) * 1e-9 for _, m in rows])
    finite = np.array([math.isfinite(m.pose.pose.position.x) and math.isfinite(m.twist.twist.linear.x)
                       for _, m in rows])
    return t, finite


def test_state_drop_out_zeroes_thrust_within_half_a_second_and_control_resumes(failsafe_run):
    msgs = failsafe_run["messages"]
    stamps, _ = _state_times(msgs)
    steps = np.diff(stamps)
    i = int(np.argmax(steps))
    t_last, t_back = stamps[i], stamps[i + 1]  # the sensor drop-out: no state messages in between
    assert DROPOUT[1] - 0.15 <= t_back - t_last <= DROPOUT[1] + 0.5
    assert np.all(np.delete(steps, i) < 0.5)  # the stream is otherwise uninterrupted
    t, a = _pairs(msgs)
    # still controlling right after the last state (thrust is not zeroed early) ...
    early = (t > t_last + 0.05) & (t < t_last + 0.45)
    assert early.any() and np.all(np.abs(a[early]).max(axis=1) > 0)
    # ... zero thrust within 0.5 s of the first missing state (last + 0.1 s): the fail-safe trips
    # when the last state is 0.5 s old, checked at 20 Hz. The commands carry no stamp: their time
    # is the recorder's clock when its callback ran, which on a busy machine lags by up to a
    # period (measured once: 0.614 s after the last state), hence 0.1 s more
    zero = (t > t_last) & (np.abs(a).max(axis=1) == 0.0)
    t_zero = t[zero].min()
    assert t_zero <= t_last + 0.1 + 0.5 + 0.1, t_zero - t_last
    held = (t >= t_zero) & (t < t_back)
    assert np.all(a[held] == 0.0)
    # the frontseat's thrusters got zero for the rest of the drop-out
    log = failsafe_run["log"]
    log_t = (log["stamp_ns"] - msgs["origin_ns"]) * 1e-9
    applied = (log_t >= t_zero + 0.1) & (log_t < t_back - 0.1)
    assert applied.sum() >= 10 and np.all(log["commands"][applied] == 0.0)
    # control resumes by itself within two periods of the stream's return
    resumed = (t >= t_back) & (t <= t_back + 0.25)
    assert resumed.any() and np.abs(a[resumed]).max() > 0


def test_non_finite_states_trigger_the_fail_safe_with_a_reason(failsafe_run):
    msgs = failsafe_run["messages"]
    stamps, finite = _state_times(msgs)
    bad = stamps[~finite]
    assert bad.size >= 15 and np.all(np.diff(bad) < 0.5)  # the NaN fault: one stretch of NaN states
    t0, t1 = bad.min(), bad.max()
    status = [(t, json.loads(m.data)) for t, m in msgs[TOPICS["status"]]]
    reasons = {s["failsafe_reason"] for t, s in status if t0 + 0.65 <= t <= t1}
    assert reasons == {"non_finite"}
    gap = [s["failsafe_reason"] for t, s in status if s["failsafe_reason"] == "stale"]
    assert gap  # the drop-out was reported as stale data
    final = status[-1][1]
    assert final["states_rejected"]["non_finite"] == bad.size
    t, a = _pairs(msgs)
    in_nan = (t >= t0 + 0.6) & (t <= t1)
    assert in_nan.sum() >= 5 and np.all(a[in_nan] == 0.0)
    ok = [s for tt, s in status if t1 + 0.5 <= tt <= stamps.max()]
    assert ok and not ok[-1]["failsafe"]  # back to control until the run ended


def test_manual_retrain_over_ros_swaps_the_model(failsafe_run):
    msgs = failsafe_run["messages"]
    status = [(t, json.loads(m.data)) for t, m in msgs[TOPICS["status"]]]
    before = [s for t, s in status if t < RETRAIN_AT_S - 1e-6]
    after = [s for t, s in status if t > RETRAIN_AT_S + 0.5]
    assert before and after
    assert {s["model_version"] for s in before} == {1}
    assert {s["model_version"] for s in after} == {2}
    assert after[-1]["retrain_requests"] == 1
    assert after[-1]["event_counts"].get("model_swap") == 1


def test_a_model_file_named_over_ros_is_installed_and_a_missing_one_refused(failsafe_run):
    """``/c3d/model``: a path that names no file changes nothing and the status says why; the
    model file after it is loaded in the backseat and handed to the controller's ``install_model``."""
    msgs = failsafe_run["messages"]
    status = [json.loads(m.data) for _, m in msgs[TOPICS["status"]]]
    requests = [s["last_model_request"] for s in status if s["last_model_request"] is not None]
    assert requests, "no model request reached the backseat"
    refused = [r for r in requests if not r["installed"]]
    assert refused and refused[0]["path"].endswith("missing.pt") and "no such model file" in refused[0]["reason"]
    final = status[-1]
    assert final["last_model_request"] == {**final["last_model_request"], "installed": True,
                                           "path": failsafe_run["model_file"], "reason": None}
    assert final["event_counts"].get("model_installed") == 1
    detail = final["last_events"]["model_installed"]["detail"]
    assert detail["kind"] == "DeepKoopman" and detail["lifted_dim"] > 3


def test_manual_retrain_over_ros_swaps_the_c3d_model(c3d_run):
    """The retrain topic starts the C3D supervisor's Algorithm 1 and, on a changed vessel, the
    retrained model is accepted and swapped in: the status's model version goes 0 -> 1.

    Path: trigger -> EXCITING (random walk on the thrusters) -> RETRAINING -> ``retrain_done``
    accepted -> ``model_swap``; the status reports the decision's errors (``last_events``).
    """
    msgs = c3d_run["messages"]
    status = [(t, json.loads(m.data)) for t, m in msgs[TOPICS["status"]]]
    assert {s["controller"] for _, s in status} == {"c3d"}
    before = [s for _, s in status if s["retrain_requests"] == 0]  # (bag times of the first ones lag)
    assert before and {s["supervisor_state"] for s in before} == {"STATION_KEEPING"}
    assert {s["model_version"] for s in before} == {0}
    states = [s["supervisor_state"] for _, s in status]
    assert "EXCITING" in states and "RETRAINING" in states
    assert states.index("EXCITING") < states.index("RETRAINING")
    exciting = [t for t, s in status if s["supervisor_state"] == "EXCITING"]
    assert min(exciting) <= C3D_RETRAIN_AT_S + 0.3  # the trigger acted at once
    final = status[-1][1]
    assert final["retrain_requests"] == 1
    counts = final["event_counts"]
    assert counts.get("manual_trigger") == 1 and counts.get("excitation_start") == 1
    assert counts.get("detection", 0) == 0  # the manual trigger, not an alarm, started it
    assert counts.get("retrain_done") == 1, counts
    decision = final["last_events"]["retrain_done"]["detail"]
    assert decision["accepted"], f"retrain rejected: {decision}"
    assert counts.get("model_swap") == 1
    assert final["model_version"] == 1
    swapped = [t for t, s in status if s["model_version"] == 1]
    assert min(swapped) > max(exciting)  # the new model arrives after the excitation
    # during the excitation the random walk drives the thrusters: commands change every period
    t, a = _pairs(msgs)
    exc = (t > min(exciting) + 1.0) & (t < min(exciting) + 30.0)
    assert exc.sum() > 100 and np.std(a[exc], axis=0).min() > 0.05


FLEET_S = 55.0    # simulated seconds: the two tracks cross after about 30 s
FLEET_SPEED = 2.0  # simulated seconds per wall second (three nodes plan on two cores)
FLEET_TOML = """
name = "pair"
duration_s = 60.0
[environment.wind]
speed_mps = 2.0
direction_deg = 200.0
[[vessels]]
name = "a"
initial = { x_m = 0.0, y_m = 0.0, heading_deg = 0.0 }
goal = { x_m = 36.0, y_m = 0.0, heading_deg = 0.0 }
[[vessels]]
name = "b"
initial = { x_m = 18.0, y_m = -18.0, heading_deg = 90.0 }
goal = { x_m = 18.0, y_m = 18.0, heading_deg = 90.0 }
"""


def _vessel_topics(name: str) -> dict[str, str]:
    """A fleet vessel's topics as a user would spell them out (``--vessel`` gives them by default)."""
    return {"odom": f"/{name}/wamv/sensors/position/p3d_wamv", "left_cmd": f"/{name}/wamv/thrusters/left_thrust_cmd",
            "right_cmd": f"/{name}/wamv/thrusters/right_thrust_cmd", "goal": f"/{name}/c3d/goal",
            "status": f"/{name}/c3d/status"}


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory):
    """Two simulated WAM-Vs on crossing tracks over ROS under simulated time: one frontseat for
    the whole fleet file (one /clock, the same gusts), a PID backseat per vessel started with
    ``--vessel`` and nothing else (its topics under its name by default), and the fleet
    coordinator handing out the goals."""
    _require_ros()
    from c3d_asv.ros.testing import RosMaster, ros_node_argv

    work = tmp_path_factory.mktemp("fleet")
    fleet = work / "pair.toml"
    fleet.write_text(FLEET_TOML)
    bag = work / "fleet.bag"
    logs = work / "logs"
    topics = {n: _vessel_topics(n) for n in ("a", "b")}
    margins = ["--timeout", str(0.5 * FLEET_SPEED), "--max-future", str(0.5 * FLEET_SPEED)]
    with RosMaster(workdir=work) as master:
        master.set_param("/use_sim_time", True)
        recorder = master.spawn(["rosbag", "record", "-O", str(bag), "/c3d/fleet/status",
                                 *(t for n in topics for t in (topics[n]["odom"], topics[n]["goal"]))], name="rosbag")
        master.wait_for(subscribed=[topics["a"]["goal"], topics["b"]["odom"]], by=recorder, timeout_s=30)
        children = [recorder]
        for name in topics:
            children.append(master.spawn(ros_node_argv(
                "backseat", "--controller", "pid", "--scenario", str(fleet), "--vessel", name, "--sim-time",
                *margins, "--node-name", f"backseat_{name}"), name=f"backseat_{name}"))
        coordinator = master.spawn(ros_node_argv("fleet", str(fleet), "--sim-time"), name="fleet")
        children.append(coordinator)
        master.wait_for(subscribed=[topics["a"]["odom"], topics["b"]["odom"]], by=coordinator, timeout_s=60)
        front = master.spawn(ros_node_argv(
            "frontseat", str(fleet), "--seed", "1", "--duration", str(FLEET_S), "--sim-time", "--speed",
            str(FLEET_SPEED), "--wait-for-backseat", "60", "--min-subscribers", "3", "--log", str(logs)),
            name="frontseat")
        children.append(front)
        pids = master.pids()
        code = front.wait(timeout_s=60 + 3 * FLEET_S / FLEET_SPEED)
        outputs = {c.name: c.output() for c in children}
        assert code == 0, f"the frontseat exited with {code}: {outputs}"
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    msgs: dict[str, list] = {}
    with Reader(bag) as reader:
        for conn, ns, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((ns * 1e-9, store.deserialize_ros1(raw, conn.msgtype)))
    runs = {n: dict(np.load(logs / f"{n}.npz")) for n in topics}
    return {"messages": msgs, "topics": topics, "pids": pids, "outputs": outputs, "logs": runs}


def test_the_fleet_coordinator_over_ros_hands_out_goals_and_keeps_the_vessels_apart(fleet_run):
    msgs, topics = fleet_run["messages"], fleet_run["topics"]
    goals = {n: [(m.pose.position.x, m.pose.position.y) for _, m in msgs.get(topics[n]["goal"], [])] for n in topics}
    assert goals["a"] == [(36.0, 0.0)]                     # a has right of way: its own goal only
    # b: its own goal at start, then a wait point, and its goal again once a has passed (the
    # machine's load decides how many waits the run holds, and whether the last has ended)
    assert goals["b"][0] == (18.0, 18.0) and goals["b"][1] != (18.0, 18.0)
    assert (18.0, 18.0) in goals["b"][2:]
    orders = [json.loads(m.data) for _, m in msgs["/c3d/fleet/status"]]
    assert any(o["vessels"]["b"]["kind"] == "wait" and o["vessels"]["b"]["other"] == "a" for o in orders)
    assert all(msgs[topics[n]["odom"]] for n in topics)  # each vessel's state on its own topic
    a, b = fleet_run["logs"]["a"], fleet_run["logs"]["b"]
    # one frontseat, one clock: both vessels stepped at the same simulated times, the whole run
    assert np.array_equal(a["t"], b["t"]) and np.array_equal(a["stamp_ns"], b["stamp_ns"])
    assert a["t"][-1] == pytest.approx(FLEET_S)
    assert np.abs(a["commands"]).max() > 0.1 and np.abs(b["commands"]).max() > 0.1  # each driven by its backseat
    sep = np.hypot(*(a["true_eta"][:, :2] - b["true_eta"][:, :2]).T)
    assert a["true_eta"][-1, 0] > 18.0                     # a crossed b's track in the run
    assert sep.min() >= 5.0                                # without the rule they meet (< 3 m, tests/test_fleet.py)


def test_every_process_is_stopped(station_run, gps_imu_run, failsafe_run, c3d_run, fleet_run):
    for run in (station_run, gps_imu_run, failsafe_run, c3d_run, fleet_run):
        for pid in run["pids"]:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
