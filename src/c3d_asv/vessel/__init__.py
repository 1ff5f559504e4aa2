"""The plant: WAM-V 16 parameters, Fossen 3-DOF dynamics, thrusters, environment, sensors,
timed changes and the simulator."""

from c3d_asv.vessel.changes import (
    CHANGE_KINDS,
    AddedLoad,
    Configuration,
    EngineTrim,
    HullDrag,
    MotorEfficiency,
    ThrusterAngle,
    TimedChange,
)
from c3d_asv.vessel.environment import Current, Environment, WaveDrift, Wind
from c3d_asv.vessel.observation import Observation, Truth
from c3d_asv.vessel.params import PRESETS, GLFCurve, ThrustCurve, VesselParams, wamv16
from c3d_asv.vessel.sensors import SensorConfig, SensorFault
from c3d_asv.vessel.simulator import AppliedChange, BatchSimulator, Plant, Simulator, wrap_angle

__all__ = [
    "AddedLoad", "AppliedChange", "BatchSimulator", "CHANGE_KINDS", "Configuration", "Current",
    "EngineTrim", "Environment", "GLFCurve", "HullDrag", "MotorEfficiency", "Observation", "PRESETS",
    "Plant", "SensorConfig", "SensorFault", "Simulator", "ThrustCurve", "ThrusterAngle",
    "TimedChange", "Truth", "VesselParams", "WaveDrift", "Wind", "wamv16", "wrap_angle",
]
