"""Gymnasium environments; importing this module registers ``c3d_asv/StationKeeping-v0``."""

import gymnasium as gym

from c3d_asv.envs.station_keeping import StationKeepingEnv

__all__ = ["StationKeepingEnv"]

if "c3d_asv/StationKeeping-v0" not in gym.registry:
    gym.register(
        id="c3d_asv/StationKeeping-v0",
        entry_point="c3d_asv.envs.station_keeping:StationKeepingEnv",
    )
