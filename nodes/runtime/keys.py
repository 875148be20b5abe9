"""The key space of DESIGN.md, declared once: each key paired with its message type.

Nodes never spell a key by hand; they name one of these and the runtime builds
``{ns}/{suffix}`` and checks the type on every publish, subscribe and query.
"""

from __future__ import annotations

from dataclasses import dataclass

from nodes.runtime.messages import own_type

#: The largest payload a node takes on a key unless the key says otherwise: far above
#: any scan, pose or status, far below what would let one sample exhaust a node's memory.
DEFAULT_MAX_BYTES = 1 << 20
#: Grids: a 48M-cell building at 5 cm (8000 x 6000) with room to spare.
GRID_MAX_BYTES = 64 << 20


@dataclass(frozen=True)
class Topic:
    """A published key and the one message type allowed on it.

    Attributes:
        max_bytes: a larger payload is dropped undecoded (``oversize``).
        live: a sensor stream stamped with the time of its measurement, which a node
            drops when the stamp is far from its clock (``StackConfig.stamp_window_s``).
    """

    suffix: str
    msgtype: str
    max_bytes: int = DEFAULT_MAX_BYTES
    live: bool = False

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
    max_bytes: int = DEFAULT_MAX_BYTES

    def key(self, ns: str) -> str:
        return f"{ns}/{self.suffix}"


SCAN = Topic("scan", "sensor_msgs/msg/LaserScan", live=True)
ODOM = Topic("odom", "nav_msgs/msg/Odometry", live=True)
CMD_VEL = Topic("cmd_vel", "geometry_msgs/msg/Twist")
BATTERY = Topic("battery", "sensor_msgs/msg/BatteryState")
BASE_STATE = Topic("base/state", own_type("BaseState"))
POSE = Topic("pose", "geometry_msgs/msg/PoseWithCovarianceStamped", live=True)
PARTICLES = Topic("particles", "geometry_msgs/msg/PoseArray", 16 << 20, live=True)
INITIAL_POSE = Topic("initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped")
MAP = Topic("map", "nav_msgs/msg/OccupancyGrid", GRID_MAX_BYTES)
PATROL_MAP = Topic("patrol_map", "nav_msgs/msg/OccupancyGrid", GRID_MAX_BYTES)
GOAL = Topic("goal", "geometry_msgs/msg/PoseStamped")
PLAN = Topic("plan", "nav_msgs/msg/Path", 16 << 20)
NAV_STATUS = Topic("nav/status", own_type("NavStatus"))
PATROL_STATE = Topic("patrol/state", own_type("PatrolState"))
PATROL_REPORT = Topic("patrol/report", own_type("PatrolReport"))
MAP_EVENTS = Topic("map/events", own_type("IntegrationResult"))
ROSOUT = Topic("rosout", "rcl_interfaces/msg/Log")
CLOCK = Topic("clock", "rosgraph_msgs/msg/Clock")
GROUND_TRUTH = Topic("ground_truth", "geometry_msgs/msg/PoseStamped", live=True)

#: A goal on ``{ns}/goal`` whose header frame is this cancels the current goal.
CANCEL_FRAME = "cancel"
#: A goal in this frame is a pose in the map frame reached by a straight move, not a
#: plan: the last metre onto the charger, or off it (:mod:`planner.straight`).
DOCK_FRAME = "dock"

MAP_PREDICT = Service("map/predict", None, "nav_msgs/msg/OccupancyGrid")
MAP_INTEGRATE = Service("map/integrate", "nav_msgs/msg/OccupancyGrid", own_type("IntegrationResult"),
                        GRID_MAX_BYTES)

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


def stats_key(ns: str, node_name: str) -> str:
    """The queryable each node answers with its counters as JSON (:meth:`Node.stats`)."""
    return f"{ns}/@node/{node_name}/stats"


def topic_for_suffix(suffix: str) -> Topic | None:
    """The registered topic for a key suffix, e.g. for the recorder and replay."""
    for t in TOPICS:
        if t.suffix == suffix:
            return t
    return None
