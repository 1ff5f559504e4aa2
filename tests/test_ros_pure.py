"""The ROS layer's pure parts: conversions, fail-safe, backseat logic, bag reading, no-ROS behaviour.

None of these needs a ROS installation (bags are written with the pure-Python ``rosbags``).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from c3d_asv.control.base import Event
from c3d_asv.errors import C3DInputError, DataError
from c3d_asv.ros.backseat import BackseatCore
from c3d_asv.ros.bags import read_states, transitions_from_bag
from c3d_asv.ros.config import BackseatConfig, FrontseatConfig, Topics
from c3d_asv.ros.convert import (
    body_from_world, quaternion_from_yaw, state_from_odometry, world_from_body, yaw_from_quaternion,
)
from c3d_asv.ros.frontseat import ros_time_ns
from c3d_asv.ros.gate import GateSettings, StateGate

# ---------------------------------------------------------------------------------- conversions


@pytest.mark.parametrize("psi", [-3.1, -1.0, 0.0, 0.3, 1.5707963, 2.9, math.pi])
def test_yaw_round_trips_through_quaternion(psi):
    q = quaternion_from_yaw(psi)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    back = yaw_from_quaternion(*q)
    assert abs(math.atan2(math.sin(back - psi), math.cos(back - psi))) < 1e-12


def test_yaw_ignores_quaternion_norm_and_rejects_zero():
    q = np.array(quaternion_from_yaw(0.7)) * 3.0
    assert math.isclose(yaw_from_quaternion(*q), 0.7, abs_tol=1e-12)
    assert math.isnan(yaw_from_quaternion(0.0, 0.0, 0.0, 0.0))


def test_world_body_velocity_conventions():
    # heading north (psi = pi/2): moving east in the world is moving to starboard (v < 0, v to port)
    u, v = body_from_world(1.0, 0.0, math.pi / 2)
    assert math.isclose(u, 0.0, abs_tol=1e-12) and math.isclose(v, -1.0, abs_tol=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(20):
        uu, vv, psi = rng.normal(size=3)
        back = body_from_world(*world_from_body(uu, vv, psi), psi)
        assert np.allclose(back, (uu, vv), atol=1e-12)


class _Obj:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def _odom(*, sec, nsec, x, y, psi, vx, vy, r):
    q = quaternion_from_yaw(psi)
    return _Obj(
        header=_Obj(stamp=_Obj(sec=sec, nanosec=nsec)),
        pose=_Obj(pose=_Obj(position=_Obj(x=x, y=y, z=0.0), orientation=_Obj(x=q[0], y=q[1], z=q[2], w=q[3]))),
        twist=_Obj(twist=_Obj(linear=_Obj(x=vx, y=vy, z=0.0), angular=_Obj(x=0.0, y=0.0, z=r))),
    )


def test_state_from_odometry_world_and_body_twist():
    msg = _odom(sec=10, nsec=500_000_000, x=1.0, y=2.0, psi=math.pi / 2, vx=0.0, vy=2.0, r=0.1)
    stamp, eta, nu = state_from_odometry(msg, twist_frame="world")
    assert stamp == 10.5
    assert np.allclose(eta, (1.0, 2.0, math.pi / 2))
    assert np.allclose(nu, (2.0, 0.0, 0.1), atol=1e-12)  # north at heading north = surge
    _, _, nu_body = state_from_odometry(msg, twist_frame="body")
    assert np.allclose(nu_body, (0.0, 2.0, 0.1))
    with pytest.raises(C3DInputError, match="twist frame"):
        state_from_odometry(msg, twist_frame="odom")


def test_ros_time_is_exact_to_the_nanosecond():
    epoch = 1_700_000_000 * 10**9
    for k in range(0, 5000, 7):
        secs, nsecs = ros_time_ns(epoch_ns=epoch, t=k * 0.1)
        assert (secs - 1_700_000_000) * 10**9 + nsecs == k * 100_000_000


# ---------------------------------------------------------------------------------- fail-safe gate

Z = np.zeros(3)


def test_gate_accepts_fresh_states_and_times_out():
    g = StateGate(settings=GateSettings(timeout_s=0.5))
    assert g.check(now=0.0) == "no_state"
    assert g.offer(stamp=1.0, eta=Z, nu=Z, now=1.01) is None
    assert g.check(now=1.49) is None
    assert g.check(now=1.51) == "stale"
    assert g.offer(stamp=1.6, eta=Z, nu=Z, now=1.6) is None
    assert g.check(now=1.7) is None


@pytest.mark.parametrize("stamp,eta,nu,now,reason", [
    (2.0, np.array([0.0, np.nan, 0.0]), Z, 2.0, "non_finite"),
    (2.0, Z, np.array([np.inf, 0.0, 0.0]), 2.0, "non_finite"),
    (1.0, Z, Z, 2.0, "out_of_order"),       # equal to the last valid stamp
    (0.9, Z, Z, 2.0, "out_of_order"),
    (1.2, Z, Z, 2.0, "delayed"),            # newer, but already 0.8 s old on arrival
    (3.0, Z, Z, 2.0, "future_stamp"),
])
def test_gate_rejects_and_reports_the_reason(stamp, eta, nu, now, reason):
    g = StateGate(settings=GateSettings(timeout_s=0.5, max_future_s=0.5))
    assert g.offer(stamp=1.0, eta=Z, nu=Z, now=1.0) is None
    assert g.offer(stamp=stamp, eta=eta, nu=nu, now=now) == reason
    assert g.rejected[reason] == 1
    assert g.check(now=now) == reason  # 1.0 s without a valid state; the last message said why
    assert g.offer(stamp=now, eta=Z, nu=Z, now=now) is None  # a valid state clears it
    assert g.check(now=now) is None


def test_gate_settings_are_validated():
    for bad in (0.0, -1.0, math.nan, math.inf, True):
        with pytest.raises(C3DInputError, match="timeout_s"):
            GateSettings(timeout_s=bad)


# ---------------------------------------------------------------------------------- backseat core


class _Recorder:
    """A controller that records what it is given and can 'retrain'."""

    name = "recorder"

    def __init__(self, output=(0.3, -0.2), fail=False):
        self.events: list[Event] = []
        self.goals: list = []
        self.observations: list = []
        self.output = np.asarray(output, dtype=float)
        self.fail = fail
        self.version = 0
        self.resets = 0

    def reset(self, *, goal):
        self.resets += 1
        self.goals.append(goal)

    def set_goal(self, *, goal):
        self.goals.append(goal)

    def command(self, obs):
        if self.fail:
            raise RuntimeError("boom")
        self.observations.append(obs)
        return self.output.copy()

    def status(self):
        return {"state": "control", "statistic": 1.5, "model_version": self.version}

    def trigger_retrain(self, *, reason):
        self.version += 1
        self.events.append(Event(0.0, "manual_trigger", {"reason": reason}))
        self.events.append(Event(0.0, "model_swap", {"version": self.version}))


def test_core_timer_mode_observation_uses_tick_time_and_state_stamps():
    ctl = _Recorder()
    core = BackseatCore(controller=ctl, config=BackseatConfig(goal=(1.0, 2.0, 0.5)))
    assert ctl.goals == [(1.0, 2.0, 0.5)] and ctl.resets == 1
    assert core.on_state(stamp=100.0, eta=np.array([1.0, 2.0, 0.1]), nu=np.array([0.5, 0.0, 0.0]),
                         now=100.01) is None
    a = core.tick(now=100.2)
    assert np.allclose(a, (0.3, -0.2))
    obs = ctl.observations[-1]
    assert math.isclose(obs.t, 0.2) and obs.pose_stamp == 0.0 and obs.velocity_stamp == 0.0
    core.on_state(stamp=100.3, eta=np.zeros(3), nu=np.zeros(3), now=100.3)
    core.tick(now=100.3, event=True)
    assert math.isclose(ctl.observations[-1].t, 0.3) and math.isclose(ctl.observations[-1].pose_stamp, 0.3)


def test_core_timer_ticks_at_one_instant_run_the_controller_once():
    ctl = _Recorder()
    core = BackseatCore(controller=ctl, config=BackseatConfig(goal=(0.0, 0.0, 0.0), control_rate_hz=10.0))
    core.on_state(stamp=5.0, eta=Z, nu=Z, now=5.0)
    a1 = core.tick(now=5.1)
    a2 = core.tick(now=5.1)  # simulated time has not moved
    a3 = core.tick(now=5.13)
    assert len(ctl.observations) == 1 and np.array_equal(a1, a2) and np.array_equal(a1, a3)
    core.tick(now=5.2)
    assert len(ctl.observations) == 2
    # a state stamped ahead of the clock (it overtook the clock message) does not repeat a time
    core.on_state(stamp=5.35, eta=Z, nu=Z, now=5.3)
    core.tick(now=5.3)
    core.tick(now=5.4)
    times = [o.t for o in ctl.observations]
    assert len(times) == 4 and times == sorted(set(times))
    assert math.isclose(ctl.observations[2].t, 0.3) and math.isclose(ctl.observations[2].pose_stamp, 0.35)


def test_core_fail_safe_zeroes_thrust_and_resumes_by_itself():
    ctl = _Recorder(output=(2.0, -5.0))  # out of range: clipped
    core = BackseatCore(controller=ctl, config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    assert np.all(core.tick(now=0.0) == 0.0) and core.failsafe_reason == "no_state"
    core.on_state(stamp=1.0, eta=Z, nu=Z, now=1.0)
    assert np.allclose(core.tick(now=1.1), (1.0, -1.0))
    n = len(ctl.observations)
    assert np.all(core.tick(now=1.51) == 0.0) and core.failsafe_reason == "stale"
    assert len(ctl.observations) == n  # the controller is not called in fail-safe
    core.on_state(stamp=1.6, eta=np.array([np.nan, 0, 0]), nu=Z, now=1.6)
    assert np.all(core.tick(now=1.6) == 0.0) and core.failsafe_reason == "non_finite"
    core.on_state(stamp=1.7, eta=Z, nu=Z, now=1.7)
    assert np.allclose(core.tick(now=1.7), (1.0, -1.0)) and core.failsafe_reason is None
    kinds = [e.kind for e in core.events]
    assert kinds == ["goal", "resume", "failsafe", "failsafe", "resume"]  # starts in fail-safe (no_state)
    st = core.status(now=1.7)
    assert st["failsafe"] is False and st["states_rejected"]["non_finite"] == 1
    assert st["supervisor_state"] == "control" and st["detector_statistic"] == 1.5 and st["model_version"] == 0


def test_without_a_clock_no_state_is_valid_and_thrust_is_zero():
    """Under simulated time the node's clock reads NaN until the first /clock: states are then
    rejected as ``no_clock`` (not mistaken for stamps in the future), the thrust is zero, the
    status still serialises; once the clock runs, the next state is accepted."""
    import json

    ctl = _Recorder()
    core = BackseatCore(controller=ctl, config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    nan = math.nan
    assert core.on_state(stamp=100.0, eta=Z, nu=Z, now=nan) == "no_clock"
    assert np.all(core.tick(now=nan) == 0.0) and core.failsafe_reason == "no_clock"
    assert core.check(now=nan) == "no_clock" and not ctl.observations
    st = json.loads(json.dumps(core.status(now=nan), allow_nan=False))
    assert st["failsafe_reason"] == "no_clock" and st["t"] is None and st["states_rejected"]["no_clock"] == 1
    assert core.on_state(stamp=100.1, eta=Z, nu=Z, now=100.1) is None
    assert np.allclose(core.tick(now=100.15), (0.3, -0.2)) and core.failsafe_reason is None


def test_backseat_clock_reads_nan_until_simulated_time_runs():
    from c3d_asv.ros.backseat import _Clock

    class _Time:
        def __init__(self, secs, nsecs):
            self.secs, self.nsecs = secs, nsecs

    class _FakeRospy:
        now = _Time(0, 0)

        def get_rostime(self):
            return self.now

    fake = _FakeRospy()
    clock = _Clock(fake)
    assert math.isnan(clock.now())
    assert clock.seconds(_Time(1_800_000_000, 500_000_000)) == 0.5  # the first stamp sets the origin
    assert math.isnan(clock.now())  # still no clock: not 1.8e9 s in the past
    fake.now = _Time(1_800_000_000, 600_000_000)
    assert math.isclose(clock.now(), 0.6)


def test_core_without_goal_waits_and_goal_changes_use_set_goal():
    ctl = _Recorder()
    core = BackseatCore(controller=ctl, config=BackseatConfig())
    core.on_state(stamp=0.0, eta=Z, nu=Z, now=0.0)
    assert np.all(core.tick(now=0.05) == 0.0) and core.failsafe_reason == "no_goal"
    assert core.set_goal((1.0, 1.0, 0.0), now=0.05) and ctl.resets == 1
    assert not core.set_goal((1.0, 1.0, 0.0), now=0.06)  # unchanged: no reset of the controller
    assert core.set_goal((2.0, 1.0, 0.0), now=0.07) and ctl.resets == 1 and ctl.goals[-1] == (2.0, 1.0, 0.0)
    assert not core.set_goal((math.nan, 1.0, 0.0), now=0.08)
    assert np.allclose(core.tick(now=0.1), (0.3, -0.2))


def test_core_controller_errors_fail_safe_and_retrain_requests():
    ctl = _Recorder(fail=True)
    core = BackseatCore(controller=ctl, config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    core.on_state(stamp=0.0, eta=Z, nu=Z, now=0.0)
    assert np.all(core.tick(now=0.0) == 0.0) and core.failsafe_reason == "controller_error"
    assert "boom" in core.status(now=0.0)["error"]
    assert core.request_retrain(now=0.1) and ctl.version == 1
    st = core.status(now=0.1)
    assert st["model_version"] == 1 and st["event_counts"] == {"manual_trigger": 1, "model_swap": 1}

    class NoRetrain(_Recorder):
        trigger_retrain = None

    core2 = BackseatCore(controller=NoRetrain(), config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    assert core2.request_retrain(now=0.0) is False
    assert core2.events[-1].detail["supported"] is False


def test_core_model_requests_load_the_file_and_install_it_or_say_why(tmp_path):
    """A model file named on the model topic is loaded and handed to ``install_model``; a file
    that does not load, a controller that refuses (busy retraining) or cannot take a model
    leaves it as it was, and the status says why."""
    from c3d_asv.excitation import RandomWalk
    from c3d_asv.koopman import DeepKoopman, DKRParams, collect
    from c3d_asv.koopman.toys import HammersteinToy

    plant = HammersteinToy()
    data = collect(plant, RandomWalk().generate(n_steps=300, control_dt=plant.control_dt, seed=0), seed=0)
    model = DeepKoopman(DKRParams(hidden=(8,), n_lift=2, epochs=20, patience=10, seed=0)).fit(data)
    path = model.save(tmp_path / "boat.pt")

    class Installer(_Recorder):
        busy = False

        def __init__(self):
            super().__init__()
            self.installed = []

        def install_model(self, model, *, reason):
            if self.busy:
                raise C3DInputError("install_model: only while station keeping (now EXCITING)")
            self.installed.append(model)
            self.events.append(Event(0.0, "model_installed", {"reason": reason}))
            return True

    ctl = Installer()
    core = BackseatCore(controller=ctl, config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    assert core.request_model(str(path), now=1.0)
    assert len(ctl.installed) == 1 and np.array_equal(ctl.installed[0].A, model.A)
    st = core.status(now=1.0)
    assert st["last_model_request"]["installed"] is True and st["event_counts"] == {"model_installed": 1}
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    assert not core.request_model(str(bad), now=2.0) and len(ctl.installed) == 1
    assert "not a model file" in core.status(now=2.0)["last_model_request"]["reason"]
    assert not core.request_model(str(tmp_path / "missing.pt"), now=2.5)
    assert "no such model file" in core.last_model_request["reason"]
    ctl.busy = True
    assert not core.request_model(str(path), now=3.0) and len(ctl.installed) == 1
    assert "station keeping" in core.last_model_request["reason"]
    assert [e.detail["installed"] for e in core.events if e.kind == "model_request"] == [True, False, False, False]
    plain = BackseatCore(controller=_Recorder(), config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    assert not plain.request_model(str(path), now=0.0)
    assert plain.last_model_request["reason"] == "the controller cannot install a model"


def test_core_rejects_non_controllers_and_bad_configs():
    with pytest.raises(C3DInputError, match="not a Controller"):
        BackseatCore(controller=object(), config=BackseatConfig())
    with pytest.raises(C3DInputError, match="mode"):
        BackseatConfig(mode="poll")
    with pytest.raises(C3DInputError, match="goal"):
        BackseatConfig(goal=(0.0, math.nan, 0.0))
    with pytest.raises(C3DInputError, match="control_rate_hz"):
        BackseatConfig(control_rate_hz=0.0)
    with pytest.raises(C3DInputError, match="sim"):
        FrontseatConfig(speed=5.0)
    with pytest.raises(C3DInputError, match="topic"):
        Topics(odom="")


# ---------------------------------------------------------------------------------- bags


def _write_bag(path: Path, *, states, commands, odom_topic="/wamv/sensors/position/p3d_wamv"):
    """states: (t_s, x, y, psi, vx, vy, r[, received_s]); commands: {topic: [(t_s, value)]}; from 1000 s."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    base = 1000 * 10**9
    msgs = []
    for row in states:
        t, x, y, psi, vx, vy, r = row[:7]
        received = row[7] if len(row) > 7 else t + 1e-6
        ns = base + int(round(t * 1e9))
        q = quaternion_from_yaw(psi)
        m = T["nav_msgs/msg/Odometry"](
            header=T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                                                         nanosec=ns % 10**9),
                                            frame_id="map"),
            child_frame_id="wamv/base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                                 orientation=T["geometry_msgs/msg/Quaternion"](
                                                     x=q[0], y=q[1], z=q[2], w=q[3])),
                covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=vx, y=vy, z=0.0),
                                                   angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=r)),
                covariance=np.zeros(36)),
        )
        msgs.append((odom_topic, base + int(round(received * 1e9)), m))
    for topic, rows in commands.items():
        for t, value in rows:
            msgs.append((topic, base + int(round(t * 1e9)), T["std_msgs/msg/Float32"](data=value)))
    with Writer(path) as w:
        conns = {}
        for topic, bag_ns, m in sorted(msgs, key=lambda r: r[1]):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, m.__msgtype__, typestore=ts)
            w.write(conns[topic], bag_ns, ts.serialize_ros1(m, m.__msgtype__))
    return path


L, R = Topics().left_cmd, Topics().right_cmd


def test_bag_round_trip_on_the_control_grid(tmp_path):
    n = 30
    states = []
    for k in range(n):
        u, v, r = 0.1 * k, -0.01 * k, 0.002 * k
        psi = 0.05 * k
        vx, vy = world_from_body(u, v, psi)
        states.append((0.1 * k, k, 2.0 * k, psi, vx, vy, r))
    # commands 2 ms after each state (an event-driven backseat), values encode the step
    cmds = {L: [(0.1 * k + 0.002, 0.01 * k) for k in range(n)], R: [(0.1 * k + 0.002, -0.01 * k) for k in range(n)]}
    path = _write_bag(tmp_path / "run.bag", states=states, commands=cmds)
    ts = transitions_from_bag(path, control_dt=0.1)
    assert len(ts) == n - 1
    assert np.allclose(ts.t, 0.1 * np.arange(n - 1))
    k = np.arange(n - 1)
    assert np.allclose(ts.nu, np.c_[0.1 * k, -0.01 * k, 0.002 * k], atol=1e-12)
    assert np.allclose(ts.nu_next, np.c_[0.1 * (k + 1), -0.01 * (k + 1), 0.002 * (k + 1)], atol=1e-12)
    assert np.allclose(ts.a, np.c_[0.01 * k, -0.01 * k], atol=1e-6)  # Float32 precision
    assert ts.segments() == [(0, n - 1)]
    # body-frame twist read as world gives different velocities: the frame matters
    ts_body = transitions_from_bag(path, control_dt=0.1, twist_frame="body")
    assert not np.allclose(ts_body.nu, ts.nu, atol=1e-3)


def test_bag_gaps_bad_states_and_command_timing(tmp_path):
    states = []
    for k in list(range(10)) + list(range(13, 20)):  # a 0.4 s gap: 2 grid points missing
        states.append((0.1 * k, 0.0, 0.0, 0.0, 0.1 * k, 0.0, 0.0))
    states.insert(5, (0.35, np.nan, 0.0, 0.0, 0.0, 0.0, 0.0))      # non-finite: discarded
    states.append((0.2, 0.0, 0.0, 0.0, 9.0, 0.0, 0.0, 0.75))       # arrives after 0.7: out of order
    cmds = {L: [(0.03, 0.5), (0.17, 0.7)], R: [(0.0, -0.5)]}
    path = _write_bag(tmp_path / "gaps.bag", states=states, commands=cmds)
    st = read_states(path)
    assert st.discarded == 2 and len(st.stamp_ns) == 17
    ts = transitions_from_bag(path, control_dt=0.1)
    # 20 grid points, 19 transitions; the gap removes transitions 9->10, 10->11, 11->12, 12->13
    assert len(ts) == 19 - 4
    assert [tuple(s) for s in ts.segments()] == [(0, 9), (9, 15)]
    # the command in effect at t_k + dt/2: 0.05 -> 0.5 (sent 0.03), 0.15 -> 0.5, 0.25 -> 0.7 (sent 0.17)
    assert np.allclose(ts.a[:3, 0], [0.5, 0.5, 0.7])
    # held for 1.0 s, then taken as zero (VRX's command timeout)
    t_zero = ts.t[np.nonzero(ts.a[:, 0] == 0.0)[0]]
    assert t_zero.size and t_zero.min() > 0.17 + 1.0 - 0.05 - 1e-9
    assert np.all(ts.a[ts.t + 0.05 <= 1.17 + 1e-9, 0] != 0.0)
    held = transitions_from_bag(path, control_dt=0.1, cmd_timeout_s=None)
    assert np.all(held.a[:, 0][held.t > 0.2] == pytest.approx(0.7))
    # interpolation bridges a gap when allowed
    bridged = transitions_from_bag(path, control_dt=0.1, max_gap_s=0.5)
    assert len(bridged) == 19
    assert np.allclose(bridged.nu[10, 0], 1.0, atol=1e-9)  # linear between 0.9 and 1.3


def test_bag_errors_are_one_line_data_errors(tmp_path):
    with pytest.raises(DataError, match="no such bag"):
        transitions_from_bag(tmp_path / "missing.bag")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all" * 10)
    with pytest.raises(DataError, match="not a readable ROS 1 bag"):
        transitions_from_bag(junk)
    path = _write_bag(tmp_path / "nocmd.bag", states=[(0.0, 0, 0, 0, 0, 0, 0), (0.1, 0, 0, 0, 0, 0, 0)],
                      commands={L: [(0.0, 0.1)]})
    with pytest.raises(DataError, match="right_thrust_cmd"):
        transitions_from_bag(path)
    with pytest.raises(DataError, match="no topic '/other'"):
        transitions_from_bag(path, odom_topic="/other")
    with pytest.raises(DataError, match="has type"):
        transitions_from_bag(path, odom_topic=L)
    with pytest.raises(C3DInputError, match="control_dt"):
        transitions_from_bag(path, control_dt=0.0)


# ---------------------------------------------------------------------------------- without ROS


def _no_ros_env(tmp_path: Path) -> dict[str, str]:
    """An environment in which ``import rospy`` fails, as on a machine without ROS."""
    shim = tmp_path / "shim"
    (shim / "rospy").mkdir(parents=True)
    (shim / "rospy" / "__init__.py").write_text("raise ImportError('No module named rospy', name='rospy')\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(shim) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_without_ros_the_nodes_print_a_one_line_hint(tmp_path):
    env = _no_ros_env(tmp_path)
    c3d = [sys.executable, "-c", "import sys; from c3d_asv.cli import main; sys.exit(main())", "ros"]
    fast = [sys.executable, "-m", "c3d_asv.ros"]
    for argv in (c3d + ["backseat", "--controller", "pid"], c3d + ["frontseat", "nominal"],
                 fast + ["backseat", "--controller", "c3d"]):
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "ROS 1 is not installed" in lines[0] and "python3-rospy" in lines[0]


def test_rospy_is_imported_only_inside_the_ros_folder():
    src = Path(__file__).resolve().parents[1] / "src" / "c3d_asv"
    offenders = []
    for path in src.rglob("*.py"):
        if path.parent.name == "ros" and path.parent.parent == src:
            continue
        text = path.read_text(encoding="utf-8")
        if any(f"{kw} {mod}" in text for kw in ("import", "from") for mod in ("rospy", "rosbag", "rosgraph")):
            offenders.append(str(path.relative_to(src)))
    assert offenders == []


def test_cli_and_ros_modules_import_without_ros(tmp_path):
    code = textwrap.dedent("""
        import sys, importlib
        for name in ("c3d_asv.ros", "c3d_asv.ros.cli", "c3d_asv.ros.backseat", "c3d_asv.ros.frontseat",
                     "c3d_asv.ros.bags", "c3d_asv.ros.testing", "c3d_asv.ros.probe", "c3d_asv.bench.ros"):
            importlib.import_module(name)
        from c3d_asv.cli import build_parser
        build_parser().parse_args(["ros", "backseat", "--controller", "x"])
        from c3d_asv.ros.runtime import ros_available
        assert not ros_available()
        assert "rospy" not in sys.modules, "rospy imported"
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], env=_no_ros_env(tmp_path), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-2000:]


def test_collect_from_bag_writes_the_training_set(tmp_path, capsys):
    import json as _json

    from c3d_asv.cli import main
    from c3d_asv.koopman.data import TransitionSet

    states = [(0.1 * k, 0.0, 0.0, 0.0, 0.05 * k, 0.0, 0.0) for k in range(12)]
    cmds = {L: [(0.1 * k + 0.001, 0.2) for k in range(12)], R: [(0.1 * k + 0.001, 0.4) for k in range(12)]}
    bag = _write_bag(tmp_path / "run.bag", states=states, commands=cmds)
    out = tmp_path / "data.npz"
    assert main(["collect", "--from-bag", str(bag), "--out", str(out)]) == 0
    summary = _json.loads(capsys.readouterr().out)
    assert summary["transitions"] == 11 and summary["segments"] == 1
    data = TransitionSet.load(out)
    assert len(data) == 11 and np.allclose(data.a, [[0.2, 0.4]] * 11, atol=1e-6)
    assert main(["collect", "--from-bag", str(tmp_path / "none.bag"), "--out", str(out)]) == 2
    assert "no such bag" in capsys.readouterr().err


# ---------------------------------------------------------------------------------- GPS + IMU


class _Const:
    name = "const"

    def __init__(self):
        self.events = []

    def reset(self, *, goal):
        pass

    def command(self, obs):
        return np.array([0.5, -0.5])

    def status(self):
        return {}


def _enu_exact(lat_deg, lon_deg, datum):
    """East / north of a point at zero height from the datum, exactly (WGS 84 -> ECEF -> ENU)."""
    from c3d_asv.ros.gpsimu import WGS84_A, WGS84_E2

    def ecef(lat, lon):
        phi, lam = math.radians(lat), math.radians(lon)
        n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
        return np.array([n * math.cos(phi) * math.cos(lam), n * math.cos(phi) * math.sin(lam),
                         n * (1.0 - WGS84_E2) * math.sin(phi)])

    d = ecef(lat_deg, lon_deg) - ecef(datum.lat_deg, datum.lon_deg)
    phi, lam = math.radians(datum.lat_deg), math.radians(datum.lon_deg)
    east = -math.sin(lam) * d[0] + math.cos(lam) * d[1]
    north = -math.sin(phi) * math.cos(lam) * d[0] - math.sin(phi) * math.sin(lam) * d[1] + math.cos(phi) * d[2]
    return east, north


@pytest.mark.parametrize("lat0,lon0", [(-33.7227, 150.674), (0.0, 0.0), (47.5, -122.3), (65.0, 179.9995)])
def test_gps_local_frame_is_within_a_centimetre_over_100_m(lat0, lon0):
    from c3d_asv.ros.gpsimu import Datum, geodetic_from_local, local_from_geodetic

    datum = Datum(lat0, lon0)
    rng = np.random.default_rng(7)
    for east, north in [(100.0, 0.0), (0.0, 100.0), (-70.7, 70.7), *rng.uniform(-70.0, 70.0, size=(20, 2))]:
        # a point (east, north) metres away on the exact tangent plane, as latitude / longitude
        lat, lon = geodetic_from_local(east=east, north=north, datum=datum)
        for _ in range(5):  # refine so that the exact ENU of (lat, lon) is (east, north)
            e, n = _enu_exact(lat, lon, datum)
            lat += math.degrees((north - n) / datum.radii()[0])
            lon += math.degrees((east - e) / datum.radii()[1])
        e, n = _enu_exact(lat, lon, datum)
        assert math.hypot(e - east, n - north) < 1e-6
        x, y = local_from_geodetic(lat_deg=lat, lon_deg=lon, datum=datum)
        assert math.hypot(x - east, y - north) < 0.01, (lat0, east, north, x, y)
        back = geodetic_from_local(east=x, north=y, datum=datum)
        assert abs(back[0] - lat) < 1e-12 and abs((back[1] - lon + 180) % 360 - 180) < 1e-12
    # one degree of latitude is about 111 km, of longitude cos(lat) times that
    x, y = local_from_geodetic(lat_deg=lat0 + 1e-3, lon_deg=lon0, datum=datum)
    assert abs(x) < 1e-9 and 110.5 < y < 111.8
    with pytest.raises(C3DInputError):
        Datum(91.0, 0.0)


def test_gps_imu_fusion_heading_body_velocity_and_stamps():
    from c3d_asv.ros.gpsimu import Datum, GpsImuFusion, geodetic_from_local

    datum = Datum(-33.7, 150.7)
    f = GpsImuFusion(datum=datum, max_spread_s=0.5)
    psi = 2.4
    q = quaternion_from_yaw(psi)
    lat, lon = geodetic_from_local(east=12.0, north=-5.0, datum=datum)
    vx, vy = world_from_body(1.2, -0.3, psi)
    assert f.on_imu(stamp=1.0, q=q, r=0.05) is None
    assert f.on_velocity(stamp=1.0, east=vx, north=vy) is None
    stamp, eta, nu = f.on_fix(stamp=1.0, lat_deg=lat, lon_deg=lon)
    assert stamp == 1.0
    assert np.allclose(eta, (12.0, -5.0, psi), atol=1e-9)
    assert np.allclose(nu, (1.2, -0.3, 0.05), atol=1e-12)
    # a non-planar IMU orientation: the yaw is the ENU heading (z-y-x Euler yaw)
    roll, pitch, yaw = 0.1, -0.05, -2.0
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    q3 = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
          cr * cp * cy + sr * sp * sy)
    # one state per complete set, stamped with the newest message
    assert f.on_fix(stamp=1.1, lat_deg=lat, lon_deg=lon) is None
    assert f.on_fix(stamp=1.2, lat_deg=lat, lon_deg=lon) is None
    assert f.on_velocity(stamp=1.15, east=vx, north=vy) is None
    stamp, eta, _ = f.on_imu(stamp=1.25, q=q3, r=0.0)
    assert stamp == 1.25 and math.isclose(eta[2], yaw, abs_tol=1e-12)
    # a message older than its stream's previous one: a state with its stamp (the gate rejects it)
    assert f.on_velocity(stamp=1.1, east=vx, north=vy)[0] == 1.1
    # streams too far apart: stamped with the oldest (the gate rejects it as delayed)
    assert f.on_velocity(stamp=1.3, east=vx, north=vy) is None
    assert f.on_fix(stamp=2.0, lat_deg=lat, lon_deg=lon) is None
    assert f.on_imu(stamp=2.0, q=q, r=0.0)[0] == 1.3


def test_gps_imu_fusion_first_fix_datum_and_fail_safe():
    from c3d_asv.ros.gpsimu import GpsImuFusion

    f = GpsImuFusion()
    q = quaternion_from_yaw(0.0)
    f.on_imu(stamp=0.0, q=q, r=0.0)
    f.on_velocity(stamp=0.0, east=0.0, north=0.0)
    _, eta, _ = f.on_fix(stamp=0.0, lat_deg=40.0, lon_deg=-3.0)
    assert np.allclose(eta[:2], 0.0) and f.datum.lat_deg == 40.0
    core = BackseatCore(controller=_Const(), config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    state = f.on_imu(stamp=0.1, q=q, r=0.0), f.on_velocity(stamp=0.1, east=0.0, north=0.0)
    stamp, eta, nu = f.on_fix(stamp=0.1, lat_deg=math.nan, lon_deg=-3.0)
    assert state == (None, None)
    assert core.on_state(stamp=stamp, eta=eta, nu=nu, now=0.1) == "non_finite"
    f.on_imu(stamp=0.2, q=(0.0, 0.0, 0.0, 0.0), r=0.0)
    f.on_velocity(stamp=0.2, east=0.0, north=0.0)
    assert core.on_state(**dict(zip(("stamp", "eta", "nu"), f.on_fix(stamp=0.2, lat_deg=40.0, lon_deg=-3.0))),
                         now=0.2) == "non_finite"  # the zero quaternion is not a heading
    f.on_imu(stamp=0.3, q=q, r=0.0)
    f.on_velocity(stamp=0.3, east=0.0, north=0.0)
    stamp, eta, nu = f.on_fix(stamp=0.3, lat_deg=40.0, lon_deg=-3.0)
    assert core.on_state(stamp=stamp, eta=eta, nu=nu, now=0.3) is None
    assert core.tick(now=0.35).tolist() == [0.5, -0.5]
    assert core.tick(now=0.9).tolist() == [0.0, 0.0] and core.failsafe_reason == "stale"


def test_backseat_config_state_source_and_datum_are_validated():
    cfg = BackseatConfig(state_source="gps_imu", datum=(10, 20))
    assert cfg.datum == (10.0, 20.0)
    for bad in (dict(state_source="gps"), dict(datum=(1.0,)), dict(datum=(100.0, 0.0))):
        with pytest.raises(C3DInputError):
            BackseatConfig(**bad)
    with pytest.raises(C3DInputError):
        FrontseatConfig(gps_datum=(0.0, 200.0))


def test_backseat_controllers_take_the_velocity_lowpass_and_reject_bad_values(capsys):
    """``c3d ros backseat --velocity-lowpass S`` reaches the cascade; a negative value is a
    one-line argparse error, checked before anything is built."""
    from c3d_asv.cli import main
    from c3d_asv.ros.backseat import resolve_controller
    from c3d_asv.vessel import Simulator

    oracle = resolve_controller("oracle", plant=Simulator(), velocity_lowpass_s=0.14)
    assert oracle.cascade_params.velocity_lowpass_s == 0.14
    assert resolve_controller("oracle", plant=Simulator()).cascade_params.velocity_lowpass_s == 0.0
    with pytest.raises(SystemExit) as exc:
        main(["ros", "backseat", "--controller", "oracle", "--velocity-lowpass", "-1"])
    assert exc.value.code == 2
    assert "--velocity-lowpass" in capsys.readouterr().err.strip().splitlines()[-1]


def test_backseat_calls_a_users_factory_as_c3d_run_does(monkeypatch):
    """``--controller MODULE:FUNCTION``: ``FUNCTION(name, *, scenario, plant, seed=0, quick=False)``
    (before, ``FUNCTION()``: a factory written for ``c3d run`` failed with a traceback), and a
    factory that raises or returns no controller is one line naming --controller."""
    import study_support

    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.ros.backseat import resolve_controller
    from c3d_asv.vessel import Simulator

    seen = {}

    def spy(name, *, scenario, plant, seed, quick):
        seen.update(name=name, scenario=scenario, plant=plant, seed=seed, quick=quick)
        return study_support.own_factory(name, scenario=scenario, plant=plant, seed=seed, quick=quick)

    monkeypatch.setattr(study_support, "spy_factory", spy, raising=False)
    plant, scenario = Simulator(), load_scenario("nominal")
    ctrl = resolve_controller("study_support:spy_factory", plant=plant, scenario=scenario)
    assert ctrl.name == "spy_factory"
    assert seen == {"name": "spy_factory", "scenario": scenario, "plant": plant, "seed": 0, "quick": False}
    resolve_controller("study_support:spy_factory", plant=plant)
    assert seen["scenario"] is None
    for spec, says in (("study_support:raising_factory", "raising_factory raised RuntimeError: factory failed"),
                       ("study_support:lacking_factory", "without command(obs)"), (":", "expected package")):
        with pytest.raises(C3DInputError, match="--controller") as exc:
            resolve_controller(spec, plant=plant)
        assert says in str(exc.value) and "\n" not in str(exc.value)


def test_backseat_controllers_take_the_scenario_files_controller_tables():
    """``c3d ros backseat --scenario FILE`` builds its controller from the file's
    ``[controller.*]`` settings (here the outer loop's surge limit and the oracle's weights),
    and the real-time supervisor setting still applies on top."""
    from c3d_asv.experiments.scenario import scenario_from_dict
    from c3d_asv.ros.backseat import resolve_controller

    scn = scenario_from_dict({"name": "t", "duration_s": 10.0, "goal": {"x_m": 5.0, "y_m": 0.0, "heading_deg": 0.0},
                              "controller": {"outer": {"u_max": 0.3}, "oracle_lqr": {"q": [2.0, 0.0, 40.0]}}})
    oracle = resolve_controller("oracle", plant=scn.make_plant(), settings=scn.controller_settings())
    assert oracle.outer.params.u_max == 0.3 and oracle.inner.params.q == (2.0, 0.0, 40.0)
    assert resolve_controller("oracle", plant=scn.make_plant()).outer.params.u_max == 0.6
