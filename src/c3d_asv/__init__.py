"""c3d-asv: cascade control with change point detection and deep Koopman learning for ASVs.

Layers (each a sub-package):

- :mod:`c3d_asv.vessel`: the plant (WAM-V 16 parameters, Fossen 3-DOF dynamics, thrusters,
  environment, sensors, timed changes, the simulator).
- :mod:`c3d_asv.excitation`: random-walk excitation and step-response identification.
- :mod:`c3d_asv.koopman`: the deep Koopman representation and linear baselines.
- :mod:`c3d_asv.detection`: online change point detectors.
- :mod:`c3d_asv.control`: outer loop, Koopman LQR with integrator, PID, oracle, C3D supervisor.
- :mod:`c3d_asv.experiments`: scenario files, runs, studies, metrics, figures, reports.
- :mod:`c3d_asv.envs`: the Gymnasium environment.
- :mod:`c3d_asv.ros`: ROS 1 nodes (the only place that imports rospy).
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
