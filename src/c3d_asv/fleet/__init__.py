"""Several vessels in one stretch of water (the paper's future work: multi-agent systems).

Each vessel keeps its own controller (a whole C3D: model, detector, relearning); a decentralised
give-way rule over the positions they broadcast keeps them apart (:mod:`.separation`). Fleet
files (:mod:`.scenario`) list the vessels; ``c3d fleet FILE`` runs one (:mod:`.run`).
"""

from c3d_asv.fleet.run import FleetResult, run_fleet, separation_metrics, write_fleet
from c3d_asv.fleet.scenario import FleetScenario, fleet_from_dict, load_fleet
from c3d_asv.fleet.separation import Order, SeparationParams, SeparationRule, closest_approach

__all__ = [
    "FleetResult",
    "FleetScenario",
    "Order",
    "SeparationParams",
    "SeparationRule",
    "closest_approach",
    "fleet_from_dict",
    "load_fleet",
    "run_fleet",
    "separation_metrics",
    "write_fleet",
]
