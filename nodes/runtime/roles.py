"""The roles of DESIGN.md's process table and each role's key contract, declared once.

A role is what a node is *for* (the localiser, the planner, ...); an implementation is
the program that fills it (:mod:`nodes.runtime.registry`). Two implementations of a role
are interchangeable when both keep the role's contract:

* ``publishes``: every key here, with its registered type (:mod:`nodes.runtime.keys`),
  and no other key, apart from the log records on ``{ns}/rosout`` that every node
  publishes.
* ``subscribes``: the keys an implementation may read; one need not read them all (a
  ground-truth localiser reads none of the scans). Under ``use_sim_time`` every node
  also reads ``{ns}/clock``, and an implementation for simulation only may read
  ``{ns}/ground_truth``.
* ``serves`` / ``calls``: the queryables it answers and the ones it queries.
* the liveliness token ``{ns}/@node/{name}``, with the node's name from its config
  section (by default the role's name), declared once it is set up.

The contract tests (``tests/nodes/test_contracts.py``) hold every registered
implementation to its role's contract.
"""

from __future__ import annotations

from dataclasses import dataclass

from nodes.runtime import keys
from nodes.runtime.keys import Service, Topic

#: Published by every node, whatever its role.
EVERY_NODE_PUBLISHES: tuple[Topic, ...] = (keys.ROSOUT,)
#: Read by every node under ``use_sim_time``.
EVERY_NODE_MAY_READ: tuple[Topic, ...] = (keys.CLOCK,)
#: What only the simulator knows; an implementation for simulation may read it.
SIMULATION_ONLY: tuple[Topic, ...] = (keys.GROUND_TRUTH,)


@dataclass(frozen=True)
class Role:
    """One role's key contract (see the module docstring).

    Attributes:
        reads_everything: the role subscribes ``{ns}/**`` (the recorder).
    """

    name: str
    does: str
    subscribes: tuple[Topic, ...] = ()
    publishes: tuple[Topic, ...] = ()
    serves: tuple[Service, ...] = ()
    calls: tuple[Service, ...] = ()
    reads_everything: bool = False

    def may_read(self, topic: Topic, simulation: bool = False) -> bool:
        """Whether an implementation of this role may subscribe ``topic``."""
        return (self.reads_everything or topic in self.subscribes
                or topic in EVERY_NODE_MAY_READ or (simulation and topic in SIMULATION_ONLY))

    def may_publish(self, topic: Topic) -> bool:
        return topic in self.publishes or topic in EVERY_NODE_PUBLISHES


ROLES: dict[str, Role] = {r.name: r for r in (
    Role("sim", "the world and the robot's devices (CAN base, laser) on loopback",
         publishes=(keys.CLOCK, keys.GROUND_TRUTH)),
    Role("driver", "the base over CAN and the laser",
         subscribes=(keys.CMD_VEL,),
         publishes=(keys.SCAN, keys.ODOM, keys.BATTERY, keys.BASE_STATE)),
    Role("localiser", "the robot's pose in the map frame",
         subscribes=(keys.SCAN, keys.ODOM, keys.MAP, keys.INITIAL_POSE),
         publishes=(keys.POSE, keys.PARTICLES)),
    Role("mapper", "a patrol map from scans at the localiser's pose",
         subscribes=(keys.SCAN, keys.POSE, keys.ODOM, keys.MAP, keys.PATROL_STATE),
         publishes=(keys.PATROL_MAP,), calls=(keys.MAP_INTEGRATE,)),
    Role("map_server", "the FreMEn grid: integrates patrol maps, predicts maps",
         subscribes=(keys.PATROL_MAP, keys.PATROL_STATE),
         publishes=(keys.MAP, keys.MAP_EVENTS),
         serves=(keys.MAP_PREDICT, keys.MAP_INTEGRATE)),
    Role("planner", "global plans, local control and recoveries towards a goal",
         subscribes=(keys.GOAL, keys.POSE, keys.SCAN, keys.ODOM, keys.BASE_STATE, keys.MAP),
         publishes=(keys.CMD_VEL, keys.PLAN, keys.NAV_STATUS)),
    Role("patrol", "the routine: undock, waypoints, dock, on a schedule",
         subscribes=(keys.POSE, keys.NAV_STATUS, keys.BATTERY, keys.BASE_STATE, keys.MAP,
                     keys.MAP_EVENTS),
         publishes=(keys.GOAL, keys.PATROL_STATE, keys.PATROL_REPORT)),
    Role("recorder", "everything on {ns}/** into rerun", reads_everything=True),
)}


def role(name: str) -> Role:
    try:
        return ROLES[name]
    except KeyError:
        raise ValueError(f"no role {name!r} (roles: {', '.join(ROLES)})") from None
