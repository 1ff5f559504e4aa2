"""``c3d ros backseat``, ``c3d ros frontseat`` and ``c3d ros fleet``: the ROS 1 nodes.

``rospy`` is imported only when a node starts; without ROS the command prints a one-line hint
and exits with code 2.

``python -m c3d_asv.ros NODE ...`` runs the same nodes without loading the other commands
(faster start-up).

Examples::

    c3d ros frontseat nominal --sim-time --speed 5 --wait-for-backseat 20
    c3d ros backseat --controller pid --scenario nominal --sim-time --mode event
    c3d ros frontseat nominal --publish-gps-imu --gps-datum -33.7227 150.674
    c3d ros backseat --controller c3d --scenario nominal --state-source gps_imu --datum -33.7227 150.674
    rostopic pub -1 /c3d/retrain std_msgs/Empty
    c3d ros fleet docs/examples/fleets/crossing.toml --sim-time     # plus a backseat per vessel
    c3d ros backseat --controller c3d --scenario docs/examples/fleets/crossing.toml --vessel alpha --sim-time
    c3d ros frontseat docs/examples/fleets/crossing.toml --sim-time --speed 2   # the whole fleet, one /clock

With ``--vessel NAME`` every topic not given defaults to its default under ``/NAME``
(``/alpha/wamv/thrusters/left_thrust_cmd``, ``/alpha/c3d/goal``, ...), the names the fleet
coordinator and a fleet's frontseat use.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from c3d_asv.cli_types import OneLineParser, duration, nonnegative_float, positive_float, positive_int, rate_hz, seed
from c3d_asv.errors import C3DInputError

__all__ = ["register", "main", "add_nodes"]


def _topic_args(p: argparse.ArgumentParser, *, which: tuple[str, ...]) -> None:
    from c3d_asv.ros.config import Topics

    d = Topics()
    helps = {
        "odom": "vessel state, nav_msgs/Odometry",
        "left_cmd": "port thrust command, std_msgs/Float32",
        "right_cmd": "starboard thrust command, std_msgs/Float32",
        "goal": "goal, geometry_msgs/PoseStamped (local ENU)",
        "retrain": "manual retrain trigger, std_msgs/Empty",
        "model": "model file to install, std_msgs/String (its path on the node's computer)",
        "status": "status, std_msgs/String JSON",
        "truth": "true state, nav_msgs/Odometry",
        "gps_fix": "GPS fix, sensor_msgs/NavSatFix",
        "gps_vel": "GPS velocity (ENU), geometry_msgs/Vector3Stamped",
        "imu": "IMU, sensor_msgs/Imu",
    }
    for name in which:
        flag = "--" + name.replace("_", "-") + "-topic"
        p.add_argument(flag, dest=f"topic_{name}", default=None,
                       help=f"{helps[name]} (default {getattr(d, name)}; with --vessel NAME, /NAME{getattr(d, name)})")


def _topics(args: argparse.Namespace, *, vessel: str | None = None):
    """The topics given on the command line; the others the defaults, under ``/{vessel}`` with ``--vessel``."""
    from dataclasses import replace

    from c3d_asv.ros.config import Topics

    base = Topics() if vessel is None else Topics().namespaced(vessel)
    given = {k[len("topic_"):]: v for k, v in vars(args).items() if k.startswith("topic_") and v is not None}
    return replace(base, **given)


def _scenario(path: str, vessel: str | None):
    """The scenario ``path``, or with ``vessel`` the scenario of that vessel of the fleet file ``path``."""
    from c3d_asv.fleet.scenario import is_fleet_file, load_fleet

    if vessel is None:
        from c3d_asv.experiments.scenario import load_scenario

        if is_fleet_file(path):
            fleet = load_fleet(path)
            raise C3DInputError(f"--scenario {path} is a fleet file: give --vessel NAME, one of "
                                f"{', '.join(fleet.vessel_names)}")
        return load_scenario(path)

    if not is_fleet_file(path):
        if Path(path).is_file():
            from c3d_asv.experiments.scenario import load_scenario

            load_scenario(path)  # a broken file: what is wrong with it
        raise C3DInputError(f"--vessel {vessel}: {path} is not a fleet file ([[vessels]] tables); --vessel picks "
                            f"one vessel of a fleet file, without it give a scenario name or file")
    fleet = load_fleet(path)
    if vessel not in fleet.vessel_names:
        raise C3DInputError(f"--vessel: {vessel!r} is not in {path} ({', '.join(fleet.vessel_names)})")
    return fleet.vessels[fleet.vessel_names.index(vessel)]


def _fleet(args: argparse.Namespace) -> int:
    from c3d_asv.fleet.scenario import load_fleet
    from c3d_asv.ros.fleet import FleetTopics, run_fleet_coordinator
    from c3d_asv.ros.runtime import require_ros

    require_ros()
    fleet = load_fleet(args.file)
    topics = FleetTopics(odom=args.odom_topic, goal=args.goal_topic, status=args.status_topic,
                         fleet_status=args.fleet_status_topic)
    return run_fleet_coordinator(fleet, topics=topics, rate_hz=args.rate, timeout_s=args.timeout,
                                 twist_frame=args.twist_frame, sim_time=args.sim_time, node_name=args.node_name,
                                 master_timeout_s=args.master_timeout)


def _backseat(args: argparse.Namespace) -> int:
    from c3d_asv.ros.backseat import resolve_controller, run_backseat
    from c3d_asv.ros.config import BackseatConfig
    from c3d_asv.ros.gate import GateSettings
    from c3d_asv.ros.runtime import require_ros

    require_ros()  # fail fast with the hint, before building a controller
    goal = None
    plant = None
    settings = None
    scenario = None
    if args.scenario is not None:
        scenario = _scenario(args.scenario, args.vessel)
        goal = scenario.goal
        plant = scenario.make_plant(changes=False, faults=False)
        settings = scenario.controller_settings()
    if args.goal is not None:
        x, y, heading_deg = args.goal
        goal = (x, y, math.radians(heading_deg))
    rate = args.rate
    if rate is None:
        rate = 1.0 / plant.control_dt if plant is not None else 10.0
    elif plant is not None and abs(1.0 / rate - plant.control_dt) > 1e-9:
        raise C3DInputError(f"--rate {rate:g} Hz does not match the scenario's control period {plant.control_dt:g} s")
    if plant is None:
        from c3d_asv.vessel import Simulator

        plant = Simulator(control_dt=1.0 / rate)
    config = BackseatConfig(
        topics=_topics(args, vessel=args.vessel), control_rate_hz=rate, mode=args.mode,
        gate=GateSettings(timeout_s=args.timeout, max_future_s=args.max_future),
        watchdog_hz=args.watchdog_hz, status_rate_hz=args.status_hz, twist_frame=args.twist_frame,
        goal=goal, sim_time=args.sim_time, node_name=args.node_name,
        state_source=args.state_source, datum=tuple(args.datum) if args.datum is not None else None,
    )
    controller = resolve_controller(args.controller, plant=plant, realtime=True,
                                    detector_weather=args.detector_weather, detector_logs=args.detector_logs,
                                    velocity_lowpass_s=args.velocity_lowpass, settings=settings, scenario=scenario)
    return run_backseat(controller, config, master_timeout_s=args.master_timeout)


def _frontseat(args: argparse.Namespace) -> int:
    from c3d_asv.fleet.scenario import is_fleet_file, load_fleet
    from c3d_asv.ros.config import FrontseatConfig
    from c3d_asv.ros.frontseat import run_fleet_frontseat, run_frontseat
    from c3d_asv.ros.runtime import require_ros

    fleet = args.vessel is None and is_fleet_file(args.scenario)
    if fleet and args.log is not None:
        if str(args.log).endswith(".npz"):
            raise C3DInputError(f"--log: a fleet's frontseat writes one log per vessel, give a folder (got {args.log!r})")
    elif args.log is not None and not str(args.log).endswith(".npz"):
        raise C3DInputError(f"--log: the run log is a NumPy archive, use a .npz name (got {args.log!r})")
    if args.log is not None:  # checked now: the log is written when the run ends
        from c3d_asv.io import output_problem

        if not args.log:
            raise C3DInputError("--log: must name a path")
        problem = output_problem(args.log, folder=fleet)
        if problem is not None:
            raise C3DInputError(f"--log: {args.log}: {problem}")
    require_ros()
    config = FrontseatConfig(
        topics=_topics(args, vessel=args.vessel), speed=args.speed, sim_time=args.sim_time,
        cmd_timeout_s=args.cmd_timeout,
        twist_frame=args.twist_frame, publish_goal=not args.no_goal, duration_s=args.duration,
        wait_for_backseat_s=args.wait_for_backseat,
        min_state_subscribers=args.min_subscribers, epoch_s=args.epoch, node_name=args.node_name,
        publish_gps_imu=args.publish_gps_imu, gps_datum=tuple(args.gps_datum),
    )
    if fleet:
        return run_fleet_frontseat(load_fleet(args.scenario), config, seed=args.seed, log_dir=args.log,
                                   master_timeout_s=args.master_timeout)
    scenario = _scenario(args.scenario, args.vessel)
    plant_seed = scenario.seed if args.seed is None else args.seed
    return run_frontseat(scenario, config, seed=plant_seed, log_path=args.log, master_timeout_s=args.master_timeout)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``c3d ros backseat|frontseat|fleet`` to the ``c3d`` command."""
    p = sub.add_parser("ros", help="ROS 1 nodes: the C3D backseat, a simulator frontseat, a fleet coordinator")
    add_nodes(p.add_subparsers(dest="node", required=True, metavar="NODE"))


def main(argv: list[str] | None = None) -> int:
    """``python -m c3d_asv.ros backseat|frontseat ...``: the same nodes, without loading the other commands."""
    import sys

    from c3d_asv.io import describe_os_error

    parser = OneLineParser(prog="c3d ros", description="ROS 1 nodes of c3d-asv")
    add_nodes(parser.add_subparsers(dest="node", required=True, metavar="NODE"))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except C3DInputError as exc:
        print(f"c3d: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except OSError as exc:
        print(f"c3d: error: {describe_os_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def add_nodes(nodes: argparse._SubParsersAction) -> None:
    """Add the ``backseat``, ``frontseat`` and ``fleet`` parsers."""

    b = nodes.add_parser("backseat", help="run a controller as a ROS node (state in, thrust out)")
    b.add_argument("--controller", required=True,
                   help="pid, c3d-nominal, c3d, oracle (c3d_asv.control.factory), or your own as "
                        "package.module:function, called as for c3d run: function(name, *, scenario, plant, seed, "
                        "quick) with name the function's, --scenario's scenario (else None), seed 0, quick false")
    b.add_argument("--goal", nargs=3, type=float, metavar=("X_M", "Y_M", "HEADING_DEG"),
                   help="initial goal (else --scenario's, else wait for the goal topic)")
    b.add_argument("--scenario", help="take the initial goal, the vessel and the control period from this "
                                      "scenario (name or file)")
    b.add_argument("--vessel", default=None, metavar="NAME",
                   help="--scenario is a fleet file: this vessel of it (see c3d ros fleet)")
    b.add_argument("--detector-weather", choices=("tuning", "operating"), default=None,
                   help="c3d: calibrate the change detector in the tuning problems' breezes or in "
                        "--scenario's own wind, gusts, waves and current (default: --scenario's "
                        "[controller.calibration] weather, else operating)")
    b.add_argument("--detector-logs", default=None, metavar="FILE",
                   help="c3d: calibrate the residual test's thresholds on this transition file of the boat's "
                        "nominal operation in its waters (.npz or .csv, from c3d collect --from-bag; default: "
                        "--scenario's [controller.calibration] logs, else none)")
    b.add_argument("--velocity-lowpass", type=nonnegative_float, default=None, metavar="S",
                   help="cascade controllers: time constant of a low-pass on the velocity the inner loop feeds "
                        "back, s (0: off; default: --scenario's [controller.cascade] setting, else 0)")
    b.add_argument("--mode", choices=("timer", "event"), default="timer",
                   help="timer: command on each control tick (default); event: on each state message")
    b.add_argument("--rate", type=rate_hz, default=None,
                   help="control rate, Hz (default: the scenario's, else 10)")
    b.add_argument("--timeout", type=positive_float, default=0.5,
                   help="no valid state for this long -> zero thrust, s on the node's clock (default 0.5; "
                        "under simulated time running k times faster than the wall clock, 0.5 k keeps the "
                        "same wall-clock margin)")
    b.add_argument("--max-future", type=positive_float, default=0.5,
                   help="largest accepted lead of a state stamp over the clock, s on the node's clock "
                        "(default 0.5; scale it as --timeout under accelerated simulated time: the /clock "
                        "and the state topics arrive on separate threads)")
    b.add_argument("--watchdog-hz", type=rate_hz, default=20.0, help="fail-safe check rate, Hz")
    b.add_argument("--status-hz", type=rate_hz, default=2.0, help="status rate, Hz")
    b.add_argument("--twist-frame", choices=("world", "body"), default="world",
                   help="frame of the Odometry linear twist (VRX p3d: world; REP 103: body)")
    b.add_argument("--state-source", choices=("odometry", "gps_imu"), default="odometry",
                   help="odometry: nav_msgs/Odometry (default); gps_imu: GPS fix + GPS velocity + IMU")
    b.add_argument("--datum", nargs=2, type=float, metavar=("LAT_DEG", "LON_DEG"), default=None,
                   help="gps_imu: origin of the local east/north frame (default: the first fix)")
    b.add_argument("--sim-time", action="store_true", help="use /clock (sets /use_sim_time)")
    b.add_argument("--node-name", default="c3d_backseat")
    b.add_argument("--master-timeout", type=positive_float, default=10.0, help="wait for the master, s")
    _topic_args(b, which=("odom", "left_cmd", "right_cmd", "goal", "retrain", "model", "status", "gps_fix", "gps_vel",
                                "imu"))
    b.set_defaults(func=_backseat)

    f = nodes.add_parser("frontseat", help="run the simulator behind VRX's topics")
    f.add_argument("scenario", metavar="SCENARIO",
                   help="built-in scenario name or TOML file; a fleet file: every vessel in this one node, on "
                        "one clock, each on its topics under /NAME, in the same gusts, no goal published")
    f.add_argument("--vessel", default=None, metavar="NAME",
                   help="SCENARIO is a fleet file: simulate only this vessel of it (one frontseat per vessel, "
                        "each with --no-goal; without --sim-time, as only one node may publish /clock; each "
                        "draws its own gusts)")
    f.add_argument("--seed", type=seed, default=None, help="simulator seed (default: the scenario's)")
    f.add_argument("--speed", type=positive_float, default=1.0,
                   help="simulated seconds per wall second (needs --sim-time unless 1)")
    f.add_argument("--sim-time", action="store_true", help="publish /clock and stamp with simulated time")
    f.add_argument("--duration", type=duration, default=None,
                   help="simulated s, at most 86400 (default: scenario's)")
    f.add_argument("--cmd-timeout", type=positive_float, default=1.0,
                   help="a command older than this is taken as 0, simulated s (VRX: 1.0)")
    f.add_argument("--twist-frame", choices=("world", "body"), default="world",
                   help="frame of the published linear twist (VRX p3d: world)")
    f.add_argument("--no-goal", action="store_true", help="do not publish the scenario's goal")
    f.add_argument("--wait-for-backseat", type=nonnegative_float, default=0.0, metavar="S",
                   help="wait up to S wall seconds for the backseat to connect before starting")
    f.add_argument("--min-subscribers", type=positive_int, default=1, metavar="N",
                   help="with --wait-for-backseat: state-topic connections to wait for (default 1)")
    f.add_argument("--epoch", type=positive_float, default=None,
                   help="ROS time of simulated t=0 under --sim-time, s (default: now)")
    f.add_argument("--publish-gps-imu", action="store_true",
                   help="also publish the measured state as GPS fix, GPS velocity and IMU messages")
    f.add_argument("--gps-datum", nargs=2, type=float, metavar=("LAT_DEG", "LON_DEG"),
                   default=(-33.7227, 150.6740), help="latitude, longitude of the simulator's origin, deg")
    f.add_argument("--log", default=None,
                   help="write the run (truth, measurements, commands) to this .npz (a fleet: NAME.npz in this folder)")
    f.add_argument("--node-name", default="c3d_frontseat")
    f.add_argument("--master-timeout", type=positive_float, default=10.0, help="wait for the master, s")
    _topic_args(f, which=("odom", "left_cmd", "right_cmd", "goal", "truth", "gps_fix", "gps_vel", "imu"))
    f.set_defaults(func=_frontseat)

    from c3d_asv.ros.fleet import FleetTopics

    t = FleetTopics()
    g = nodes.add_parser("fleet", help="the fleet's give-way rule: every vessel's state in, its goal out")
    g.add_argument("file", help="fleet file (TOML; see c3d fleet)")
    g.add_argument("--odom-topic", default=t.odom, help=f"each vessel's nav_msgs/Odometry ({{name}}: its name; "
                                                        f"default {t.odom})")
    g.add_argument("--goal-topic", default=t.goal, help=f"each vessel's goal, geometry_msgs/PoseStamped, latched "
                                                        f"(default {t.goal})")
    g.add_argument("--status-topic", default=t.status, help=f"each vessel's backseat status, std_msgs/String JSON "
                                                            f"(default {t.status})")
    g.add_argument("--fleet-status-topic", default=t.fleet_status,
                   help=f"the orders as JSON, std_msgs/String (default {t.fleet_status})")
    g.add_argument("--rate", type=rate_hz, default=10.0, help="rule rate, Hz (default 10)")
    g.add_argument("--timeout", type=positive_float, default=1.0,
                   help="a vessel's state older than this is a lost fix, s (default 1)")
    g.add_argument("--twist-frame", choices=("world", "body"), default="world",
                   help="frame of the Odometry linear twist (VRX p3d: world; REP 103: body)")
    g.add_argument("--sim-time", action="store_true", help="use /clock (sets /use_sim_time)")
    g.add_argument("--node-name", default="c3d_fleet")
    g.add_argument("--master-timeout", type=positive_float, default=10.0, help="wait for the master, s")
    g.set_defaults(func=_fleet)
