"""The planner's pure core: costmaps from predicted maps, global planning, local control,
recoveries, the navigator and the patrol executive's logic. No middleware here: the nodes
in ``nodes/`` wire these to Zenoh.

Submodules: :mod:`planner.seams` (the GlobalPlanner, Controller and Recovery protocols),
:mod:`planner.plugins` (their implementations by name), :mod:`planner.costmap`,
:mod:`planner.global_planner` (OMPL), :mod:`planner.local` (DWA),
:mod:`planner.recovery`, :mod:`planner.navigator`, :mod:`planner.nav_link` (the planner
node's core), :mod:`planner.patrol`, :mod:`planner.patrol_link` (the patrol node's core),
:mod:`planner.robot` and :mod:`planner.gridsearch` (a reference search for tests and
benchmarks). ``planner.global_planner`` and ``planner.plugins`` import OMPL; import them
only where planning happens.
"""

from planner.costmap import (
    Costmap,
    CostmapConfig,
    CostmapError,
    UnknownPolicy,
    build_costmap,
    mark_scan,
)
from planner.local import DwaConfig, DwaController, GoalChecker, ProgressMonitor
from planner.patrol import PatrolConfig, PatrolExecutive, PatrolReport, PatrolSchedule
from planner.recovery import RecoveryAction, RecoveryConfig, RecoveryManager
from planner.robot import RobotModel
from planner.seams import Controller, GlobalPlanner, Plan, PlanFailed, PlanFailure, Recovery, Scan

__all__ = [
    "Controller",
    "Costmap",
    "CostmapConfig",
    "CostmapError",
    "DwaConfig",
    "DwaController",
    "GlobalPlanner",
    "GoalChecker",
    "PatrolConfig",
    "PatrolExecutive",
    "PatrolReport",
    "PatrolSchedule",
    "Plan",
    "PlanFailed",
    "PlanFailure",
    "ProgressMonitor",
    "Recovery",
    "RecoveryAction",
    "RecoveryConfig",
    "RecoveryManager",
    "RobotModel",
    "Scan",
    "UnknownPolicy",
    "build_costmap",
    "mark_scan",
]
