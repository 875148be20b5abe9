"""The key space of DESIGN.md, declared once: each key paired with its message type.

Nodes never spell a key by hand; they name one of these and the runtime builds
``{ns}/{suffix}`` and checks the type on every publish, subscribe and query.
"""

from __future__ import annotations

from dataclasses import dataclass

from nodes.runtime.messages import own_type


@dataclass(frozen=True)
class Topic:
    """A published key and the one message type allowed on it."""

    suffix: str
    msgtype: str

    def key(self, ns: str) -> str:
        return f"{ns}/{self.suffix}"


@dataclass(frozen=True)
class Service:
    """A queryable key: the request payload type (or None) and the reply type.

    Parameters travel in the selector, e.g. ``robot/map/predict?t=1458518400;order=2``.
    """

    suffix: str
    request_type: str | None
    reply_type: str

    def key(self, ns: str) -> str:
        return f"{ns}/{self.suffix}"


SCAN = Topic("scan", "sensor_msgs/msg/LaserScan")
ODOM = Topic("odom", "nav_msgs/msg/Odometry")
CMD_VEL = Topic("cmd_vel", "geometry_msgs/msg/Twist")
BATTERY = Topic("battery", "sensor_msgs/msg/BatteryState")
BASE_STATE = Topic("base/state", own_type("BaseState"))
POSE = Topic("pose", "geometry_msgs/msg/PoseWithCovarianceStamped")
PARTICLES = Topic("particles", "geometry_msgs/msg/PoseArray")
INITIAL_POSE = Topic("initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped")
MAP = Topic("map", "nav_msgs/msg/OccupancyGrid")
PATROL_MAP = Topic("patrol_map", "nav_msgs/msg/OccupancyGrid")
GOAL = Topic("goal", "geometry_msgs/msg/PoseStamped")
PLAN = Topic("plan", "nav_msgs/msg/Path")
NAV_STATUS = Topic("nav/status", own_type("NavStatus"))
PATROL_STATE = Topic("patrol/state", own_type("PatrolState"))
PATROL_REPORT = Topic("patrol/report", own_type("PatrolReport"))
MAP_EVENTS = Topic("map/events", own_type("IntegrationResult"))
ROSOUT = Topic("rosout", "rcl_interfaces/msg/Log")
CLOCK = Topic("clock", "rosgraph_msgs/msg/Clock")
GROUND_TRUTH = Topic("ground_truth", "geometry_msgs/msg/PoseStamped")

#: A goal on ``{ns}/goal`` whose header frame is this cancels the current goal.
CANCEL_FRAME = "cancel"
#: A goal in this frame is a pose in the map frame reached by a straight move, not a
#: plan: the last metre onto the charger, or off it (:mod:`planner.straight`).
DOCK_FRAME = "dock"

MAP_PREDICT = Service("map/predict", None, "nav_msgs/msg/OccupancyGrid")
MAP_INTEGRATE = Service("map/integrate", "nav_msgs/msg/OccupancyGrid", own_type("IntegrationResult"))

TOPICS: tuple[Topic, ...] = (
    SCAN, ODOM, CMD_VEL, BATTERY, BASE_STATE, POSE, PARTICLES, INITIAL_POSE, MAP,
    PATROL_MAP, GOAL, PLAN, NAV_STATUS, PATROL_STATE, PATROL_REPORT, MAP_EVENTS, ROSOUT,
    CLOCK, GROUND_TRUTH,
)
SERVICES: tuple[Service, ...] = (MAP_PREDICT, MAP_INTEGRATE)


def liveliness_key(ns: str, node_name: str) -> str:
    """The liveliness token each running node declares."""
    return f"{ns}/@node/{node_name}"


def liveliness_pattern(ns: str) -> str:
    return f"{ns}/@node/*"


def node_info_key(ns: str, node_name: str) -> str:
    """The queryable each running node answers with a JSON description of itself (its
    implementation, declared keys and types, last warning): ``fremen-nav status``."""
    return f"{ns}/@node/{node_name}/info"


def node_info_pattern(ns: str) -> str:
    return f"{ns}/@node/*/info"


def topic_for_suffix(suffix: str) -> Topic | None:
    """The registered topic for a key suffix, e.g. for the recorder and replay."""
    for t in TOPICS:
        if t.suffix == suffix:
            return t
    return None
