"""dcaswarm planning layer: scenario model, dynamics, penalty DCA, MICP baseline and plans.

This package imports neither ``sim`` nor ``mavlink_bridge``.
"""

from planner.plan import IterationRecord, Method, PlanResult, PlanStatus, VehicleTrajectory
from planner.scenario import Scenario, load_scenario, scenario_from_dict
from planner.solve import plan
from planner.solver_info import DcaInfo, MicpInfo, SolverInfo

__all__ = [
    "DcaInfo",
    "MicpInfo",
    "SolverInfo",
    "IterationRecord",
    "Method",
    "PlanResult",
    "PlanStatus",
    "Scenario",
    "VehicleTrajectory",
    "load_scenario",
    "plan",
    "scenario_from_dict",
]
