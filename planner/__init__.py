"""The planner's pure core: costmaps from predicted maps, OMPL global planning, local
control, recoveries and the patrol executive's logic. No middleware here: the nodes in
``nodes/`` wire these to Zenoh.

Submodules: :mod:`planner.costmap`, :mod:`planner.global_planner`, :mod:`planner.local`,
:mod:`planner.recovery`, :mod:`planner.patrol`, :mod:`planner.gridsearch` (reference
search for tests and benchmarks) and :mod:`nodes.bench.planner_cases`. ``planner.global_planner``
imports OMPL; import it only where planning happens.
"""

from planner.costmap import (
    Costmap,
    CostmapConfig,
    CostmapError,
    UnknownPolicy,
    build_costmap,
    mark_scan,
)
from planner.local import ControllerConfig, DwaController, GoalChecker, ProgressMonitor, Scan
from planner.patrol import PatrolConfig, PatrolExecutive, PatrolReport, PatrolSchedule
from planner.recovery import RecoveryAction, RecoveryConfig, RecoveryManager

__all__ = [
    "ControllerConfig",
    "Costmap",
    "CostmapConfig",
    "CostmapError",
    "DwaController",
    "GoalChecker",
    "PatrolConfig",
    "PatrolExecutive",
    "PatrolReport",
    "PatrolSchedule",
    "ProgressMonitor",
    "RecoveryAction",
    "RecoveryConfig",
    "RecoveryManager",
    "Scan",
    "UnknownPolicy",
    "build_costmap",
    "mark_scan",
]
