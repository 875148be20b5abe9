"""Decoded views of the stack's messages: rerun archetypes, no Zenoh.

:class:`Views` turns one message, given as (key, encoding, payload bytes), into a list
of :class:`View` (entity path, archetypes, time on the session timeline). It keeps the
little state the views need: the odometry of the last seconds and the latest map → odom
correction (from ``{ns}/pose``), to put a scan in the map frame as TF would, and the
ground truth, to score the localisation error by stamp.

Entities (frame ``map``, metres, z up; the map lies at z = 0):

* ``world/map`` (GridMap, RViz map colours: white free, black occupied, green-blue
  unknown) and ``world/patrol_map`` (GridMap, RGBA: occupied orange, free faintly cyan,
  unknown transparent), both with 1 cell = resolution metres at the map's origin;
* ``world/robot/pose`` (a point, an arrow along the heading and the 2σ ellipse of x, y),
  ``world/robot/ground_truth``, ``world/robot/particles``,
  ``world/robot/scan`` (the scan's returns in the map frame), ``world/robot/plan``,
  ``world/robot/goal``, ``world/robot/initialpose``;
* scalars: ``speed/cmd_vel/{v,w}``, ``speed/odom/{v,w}`` (m/s, rad/s),
  ``battery/{percentage,voltage_v}``, ``localisation/{error_m,yaw_error_rad}`` against
  the ground truth at the pose's stamp, ``localisation/{covariance_trace_m2,yaw_std_rad}``,
  ``map/{score,unexplained,missing}`` from ``{ns}/map/events``;
* text: ``log/rosout/<node>``, ``log/nav``, ``log/patrol``, ``log/map_events``, ``log/base``.

Times: each view is on the message's own header stamp; a message without one (a Twist)
is on the session clock at arrival. A bad payload yields no view and is counted in
:attr:`Views.drops`; the raw bytes are kept by the archive regardless.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from fremen.localisation.common import compose, relative, wrap_angle
from fremen.localisation.stamped import OdomBuffer, OdomSample, StampedBuffer
from nodes.runtime import keys, messages
from nodes.runtime.inputs import odom_sample, pose_of

Pose = tuple[float, float, float]

POSE_COLOUR = (40, 120, 255)
TRUTH_COLOUR = (40, 200, 80)
SCAN_COLOUR = (230, 40, 40)
PARTICLE_COLOUR = (255, 170, 0)
PLAN_COLOUR = (170, 60, 220)
GOAL_COLOUR = (255, 0, 170)
Z_MAP, Z_PATROL, Z_ROBOT = 0.0, 0.005, 0.02


def _rgba(rgb: tuple[int, int, int]) -> np.ndarray:
    """A colour packed as rerun's 0xRRGGBBAA, which it takes without converting."""
    r, g, b = rgb
    return np.array([(r << 24) | (g << 16) | (b << 8) | 0xFF], np.uint32)

#: Keys whose views take milliseconds (a map is 10⁵-10⁶ cells): the recorder converts
#: them on a worker of their own.
HEAVY = frozenset({keys.MAP.suffix, keys.PATROL_MAP.suffix})

ROS_TEXT_LEVEL = {10: "DEBUG", 20: "INFO", 30: "WARN", 40: "ERROR", 50: "CRITICAL"}


@dataclass(frozen=True)
class ViewConfig:
    """What the decoded views show; the raw form keeps every message regardless.

    Attributes:
        scan_period_s: a scan view at most this often (session seconds; 0: every scan).
        scan_beam_step: show every k-th beam.
        odom_period_s, ground_truth_period_s: the same for odometry speeds and the
            ground-truth pose.
        particles_max: show at most this many particles (evenly subsampled).
        tf_max_age_s: a scan is placed by the map → odom correction and the odometry at its
            stamp; without odometry, by a pose (or the ground truth) at most this old.
    """

    scan_period_s: float = 0.2
    scan_beam_step: int = 2
    odom_period_s: float = 0.1
    ground_truth_period_s: float = 0.1
    particles_max: int = 2000
    tf_max_age_s: float = 1.0

    def __post_init__(self) -> None:
        for n in ("scan_period_s", "odom_period_s", "ground_truth_period_s"):
            v = getattr(self, n)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{n} must be >= 0, got {v}")
        if self.scan_beam_step < 1 or self.particles_max < 1:
            raise ValueError("scan_beam_step and particles_max must be >= 1")
        if not self.tf_max_age_s > 0:
            raise ValueError("tf_max_age_s must be positive")


@dataclass(frozen=True)
class View:
    """Archetypes for one entity, at ``t_s`` on the session timeline (None: static); or,
    with ``value``, one scalar of a time series (the recorder writes those in columns)."""

    entity: str
    archetypes: tuple[Any, ...]
    t_s: float | None
    value: float | None = None


# ---------------------------------------------------------------------- fast decoders
def pose_array_xyyaw(payload: bytes) -> tuple[float, str, np.ndarray]:
    """(stamp_s, frame_id, (N, 3) x, y, yaw) of a little-endian CDR PoseArray.

    rosbags builds one Python object per pose (55 ms for 10 000 particles); the poses
    are a packed float64 array after the header, so numpy reads them in microseconds.
    Raises :class:`messages.MessageError` on anything malformed.
    """
    try:
        if len(payload) < 4 or payload[1] != 1:
            raise ValueError("not little-endian CDR")
        body = memoryview(payload)[4:]
        sec, nsec, slen = struct.unpack_from("<iII", body, 0)
        if slen > len(body) - 12:
            raise ValueError("frame_id runs past the end")
        # The length counts one terminating NUL; a NUL inside the string is its own.
        raw = bytes(body[12:12 + slen])
        frame = (raw[:-1] if raw.endswith(b"\0") else raw).decode()
        off = (12 + slen + 3) & ~3
        (n,) = struct.unpack_from("<I", body, off)
        if n == 0:
            a = np.zeros((0, 7))
        else:
            off = (off + 4 + 7) & ~7
            if off + n * 56 != len(body):
                raise ValueError(f"{n} poses do not fit {len(body)} bytes")
            a = np.frombuffer(body, dtype="<f8", count=n * 7, offset=off).reshape(n, 7)
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        raise messages.MessageError(f"malformed PoseArray payload ({len(payload)} bytes): {exc}") from exc
    qx, qy, qz, qw = a[:, 3], a[:, 4], a[:, 5], a[:, 6]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return sec + nsec * 1e-9, frame, np.column_stack([a[:, 0], a[:, 1], yaw])


# ---------------------------------------------------------------------- archetype builders
def _xyz(xy: np.ndarray, z: float) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), z, np.float32)])


def grid_map(msg: Any, patrol: bool) -> Any:
    """A GridMap of an OccupancyGrid: row 0 at the origin, 1 cell = resolution metres."""
    cells, res, origin, _ = messages.grid_of(msg)
    h, w = cells.shape
    rot = rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(origin[2]))
    if not patrol:
        fmt = rr.components.ImageFormat(width=w, height=h, color_model="L", channel_datatype="U8")
        return rr.GridMap(data=np.ascontiguousarray(cells, np.int8).view(np.uint8).tobytes(),
                          format=fmt, cell_size=res, translation=[origin[0], origin[1], Z_MAP],
                          rotation_axis_angle=rot, colormap=rr.components.Colormap.RvizMap)
    p = np.clip(cells.astype(np.float32), 0.0, 100.0) / 100.0
    rgba = np.empty((h, w, 4), np.uint8)
    rgba[..., 0] = (120 + 135 * p).astype(np.uint8)
    rgba[..., 1] = (230 - 140 * p).astype(np.uint8)
    rgba[..., 2] = (255 - 255 * p).astype(np.uint8)
    rgba[..., 3] = np.where(cells < 0, 0, (50 + 180 * p)).astype(np.uint8)
    fmt = rr.components.ImageFormat(width=w, height=h, color_model="RGBA", channel_datatype="U8")
    return rr.GridMap(data=rgba.tobytes(), format=fmt, cell_size=res,
                      translation=[origin[0], origin[1], Z_PATROL], rotation_axis_angle=rot)


def covariance_ellipse(xy: tuple[float, float], cov_xy: np.ndarray, sigmas: float = 2.0,
                       n: int = 48) -> np.ndarray:
    """(n + 1, 2) closed outline of the ``sigmas``-σ ellipse of a 2×2 covariance."""
    c = np.asarray(cov_xy, dtype=np.float64).reshape(2, 2)
    c = 0.5 * (c + c.T)
    vals, vecs = np.linalg.eigh(c)
    radii = sigmas * np.sqrt(np.clip(vals, 0.0, None))
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(a) * radii[0], np.sin(a) * radii[1]], axis=1)
    return np.asarray(xy, dtype=np.float64) + unit @ vecs.T


def pose_archetypes(pose: Pose, colour: tuple[int, int, int], radius_m: float = 0.06) -> tuple[Any, ...]:
    """A point at the position and an arrow along the heading."""
    x, y, yaw = pose
    return (rr.Points3D([[x, y, Z_ROBOT]], radii=radius_m, colors=_rgba(colour)),
            rr.Arrows3D(origins=[[x, y, Z_ROBOT]], vectors=[[0.4 * math.cos(yaw), 0.4 * math.sin(yaw), 0.0]],
                        colors=_rgba(colour), radii=0.015))


def pose_views(entity: str, t: float, pose: Pose, colour: tuple[int, int, int],
               radius_m: float = 0.06) -> list[View]:
    return [View(entity, pose_archetypes(pose, colour, radius_m), t)]


def scalar(entity: str, t: float, value: float) -> View:
    return View(entity, (), t, float(value))


def text(entity: str, t: float, line: str, level: str = "INFO") -> View:
    return View(entity, (rr.TextLog(line, level=level),), t)


# ---------------------------------------------------------------------- the converter
class Views:
    """Message → views, with the state that spans messages (see the module notes).

    Not thread-safe; the recorder calls it from one worker (maps, which need no state,
    may be converted elsewhere with :func:`grid_map`).

    Args:
        namespace: ``{ns}``: keys outside it get no view.
        laser_mount: the laser's pose in base_link (x_m, y_m, yaw_rad), from the robot
            description.
    """

    def __init__(self, namespace: str, laser_mount: Pose, config: ViewConfig | None = None) -> None:
        self.ns = namespace
        self.mount = np.asarray(laser_mount, dtype=np.float64)
        self.cfg = config or ViewConfig()
        self.drops: Counter[str] = Counter()
        self.odom = OdomBuffer(horizon_s=30.0)
        self.truth: StampedBuffer[np.ndarray] = StampedBuffer(horizon_s=30.0)
        self._map_from_odom: tuple[float, np.ndarray] | None = None
        self._last_pose: tuple[float, np.ndarray] | None = None
        self._due: dict[str, float] = {}
        self._base_state: tuple[bool, ...] | None = None
        self._handlers = {
            keys.SCAN.suffix: self._scan, keys.ODOM.suffix: self._odom,
            keys.CMD_VEL.suffix: self._cmd_vel, keys.BATTERY.suffix: self._battery,
            keys.BASE_STATE.suffix: self._base, keys.POSE.suffix: self._pose,
            keys.INITIAL_POSE.suffix: self._initial_pose, keys.MAP.suffix: self._map,
            keys.PATROL_MAP.suffix: self._map, keys.GOAL.suffix: self._goal,
            keys.PLAN.suffix: self._plan, keys.NAV_STATUS.suffix: self._nav_status,
            keys.PATROL_STATE.suffix: self._patrol_state,
            keys.PATROL_REPORT.suffix: self._patrol_report,
            keys.MAP_EVENTS.suffix: self._map_events, keys.ROSOUT.suffix: self._rosout,
            keys.GROUND_TRUTH.suffix: self._ground_truth,
        }

    def suffix_of(self, key: str) -> str | None:
        prefix = f"{self.ns}/"
        return key[len(prefix):] if key.startswith(prefix) else None

    def convert(self, key: str, encoding: str, payload: bytes, session_t: float | None) -> list[View]:
        """The views of one message; [] for keys without a view, or a bad payload (counted)."""
        suffix = self.suffix_of(key)
        topic = keys.topic_for_suffix(suffix) if suffix is not None else None
        if topic is None:
            self.drops["unknown_key"] += 1
            return []
        if topic.suffix == keys.CLOCK.suffix:
            return []
        schema = encoding.split(";", 1)[1] if ";" in encoding else None
        if schema is not None and schema != topic.msgtype:
            self.drops["wrong_type"] += 1
            return []
        handler = self._handlers.get(topic.suffix)
        if handler is None and topic.suffix != keys.PARTICLES.suffix:
            return []
        try:
            if handler is None:
                return self._particles(payload, session_t)
            msg = messages.decode(payload, topic.msgtype)
            return handler(msg, topic.suffix, session_t)
        except (messages.MessageError, ValueError, np.linalg.LinAlgError):
            self.drops[f"malformed:{topic.suffix}"] += 1
            return []

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _stamp(msg: Any, session_t: float | None) -> float | None:
        st = getattr(getattr(msg, "header", None), "stamp", None)
        if st is not None and (st.sec or st.nanosec):
            return messages.stamp_to_s(st)
        return session_t

    def _take(self, what: str, t: float, period_s: float) -> bool:
        """Decimation on the stamps: True at most once per ``period_s``."""
        due = self._due.get(what)
        if due is not None and due - period_s <= t < due:
            return False
        self._due[what] = t + period_s
        return True

    def base_in_map(self, t: float) -> np.ndarray | None:
        """base_link in the map frame at ``t``: map → odom ⊕ odom → base_link at ``t``, or
        the latest pose (ground truth) no older than ``tf_max_age_s``."""
        max_age = self.cfg.tf_max_age_s
        if self._map_from_odom is not None:
            o = self.odom.for_scan(t, max_age)
            if isinstance(o, OdomSample):
                return compose(self._map_from_odom[1], o.pose)
        if self._last_pose is not None and abs(t - self._last_pose[0]) <= max_age:
            return self._last_pose[1]
        gt = self.truth.nearest(t)
        if gt is not None and abs(gt[0] - t) <= max_age:
            return gt[1]
        return None

    # ------------------------------------------------------------------ per key
    def _scan(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None or not self._take("scan", t, self.cfg.scan_period_s):
            return []
        base = self.base_in_map(t)
        if base is None:
            self.drops["scan_without_pose"] += 1
            return []
        r = np.asarray(msg.ranges, dtype=np.float64)
        idx = np.arange(r.size)
        keep = np.isfinite(r) & (r >= msg.range_min) & (r <= msg.range_max) & (idx % self.cfg.scan_beam_step == 0)
        a = float(msg.angle_min) + idx[keep] * float(msg.angle_increment)
        laser = compose(base, self.mount)
        ang = laser[2] + a
        xy = np.column_stack([laser[0] + r[keep] * np.cos(ang), laser[1] + r[keep] * np.sin(ang)])
        return [View("world/robot/scan", (rr.Points3D(_xyz(xy, Z_ROBOT), radii=0.025,
                                                      colors=_rgba(SCAN_COLOUR)),), t)]

    def _odom(self, msg: Any, _s: str, st: float | None) -> list[View]:
        s = odom_sample(msg)
        if s is None:
            self.drops["bad_odom"] += 1
            return []
        self.odom.add(s)
        if not self._take("odom", s.t_s, self.cfg.odom_period_s):
            return []
        return [scalar("speed/odom/v", s.t_s, s.v_mps), scalar("speed/odom/w", s.t_s, s.w_radps)]

    def _cmd_vel(self, msg: Any, _s: str, st: float | None) -> list[View]:
        if st is None:
            return []
        return [scalar("speed/cmd_vel/v", st, msg.linear.x), scalar("speed/cmd_vel/w", st, msg.angular.z)]

    def _battery(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        out = [scalar("battery/voltage_v", t, msg.voltage)]
        if math.isfinite(msg.percentage):
            out.append(scalar("battery/percentage", t, msg.percentage))
        return out

    def _base(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        names = ("motors_enabled", "estop_button", "estop_latched", "bumper", "free_run",
                 "stall", "bus_error", "charging", "docked")
        state = tuple(bool(getattr(msg, n)) for n in names)
        if t is None or state == self._base_state:
            return []
        self._base_state = state
        on = [n for n, v in zip(names, state, strict=True) if v]
        alarm = any(getattr(msg, n) for n in ("estop_button", "estop_latched", "bumper", "stall", "bus_error"))
        return [text("log/base", t, "base: " + (", ".join(on) or "all flags clear"),
                     "WARN" if alarm else "INFO")]

    def _pose(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = messages.stamp_to_s(msg.header.stamp)
        pose = pose_of(msg.pose.pose)
        if not np.all(np.isfinite(pose)):
            self.drops["bad_pose"] += 1
            return []
        self._last_pose = (t, pose)
        o = self.odom.for_scan(t, self.cfg.tf_max_age_s)
        if isinstance(o, OdomSample):
            self._map_from_odom = (t, compose(pose, relative(o.pose, np.zeros(3))))
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        arch = pose_archetypes((float(pose[0]), float(pose[1]), float(pose[2])), POSE_COLOUR)
        out = []
        if np.all(np.isfinite(cov)):
            ring = covariance_ellipse((pose[0], pose[1]), cov[:2, :2])
            arch += (rr.LineStrips3D([_xyz(ring, Z_ROBOT)], colors=_rgba(POSE_COLOUR), radii=0.01),)
            out.append(scalar("localisation/covariance_trace_m2", t, cov[0, 0] + cov[1, 1]))
            out.append(scalar("localisation/yaw_std_rad", t, math.sqrt(max(cov[5, 5], 0.0))))
        out.append(View("world/robot/pose", arch, t))
        truth = self.truth_at(t)
        if truth is not None:
            out.append(scalar("localisation/error_m", t, float(np.hypot(*(pose[:2] - truth[:2])))))
            out.append(scalar("localisation/yaw_error_rad", t, float(abs(wrap_angle(pose[2] - truth[2])))))
        return out

    def truth_at(self, t: float, max_gap_s: float = 0.2) -> np.ndarray | None:
        """The ground truth at ``t``, interpolated between the samples around it."""
        before, after = self.truth.bracket(t)
        if before is None:
            return None
        t0, a = before
        if after is None:
            return a if t - t0 <= 1e-6 else None
        t1, b = after
        if t1 - t0 > max_gap_s:
            return None
        f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        d = relative(a, b)
        return compose(a, d * f)

    def _ground_truth(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = messages.stamp_to_s(msg.header.stamp)
        p = pose_of(msg.pose)
        if not np.all(np.isfinite(p)):
            self.drops["bad_ground_truth"] += 1
            return []
        self.truth.add(t, p)
        if not self._take("ground_truth", t, self.cfg.ground_truth_period_s):
            return []
        return pose_views("world/robot/ground_truth", t, (float(p[0]), float(p[1]), float(p[2])),
                          TRUTH_COLOUR, radius_m=0.05)

    def _initial_pose(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        p = pose_of(msg.pose.pose)
        if t is None:
            return []
        return pose_views("world/robot/initialpose", t, (float(p[0]), float(p[1]), float(p[2])), (200, 200, 200))

    def _particles(self, payload: bytes, st: float | None) -> list[View]:
        stamp, _frame, xyy = pose_array_xyyaw(payload)
        t = stamp if stamp > 0 else st
        if t is None:
            return []
        if len(xyy) > self.cfg.particles_max:
            xyy = xyy[np.linspace(0, len(xyy) - 1, self.cfg.particles_max).astype(int)]
        return [View("world/robot/particles", (rr.Points3D(_xyz(xyy[:, :2], Z_ROBOT), radii=0.015,
                                                           colors=_rgba(PARTICLE_COLOUR)),), t)]

    def _map(self, msg: Any, suffix: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        patrol = suffix == keys.PATROL_MAP.suffix
        return [View("world/patrol_map" if patrol else "world/map", (grid_map(msg, patrol),), t)]

    def _goal(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        if msg.header.frame_id == keys.CANCEL_FRAME:
            return [text("log/nav", t, "goal cancelled")]
        p = pose_of(msg.pose)
        return pose_views("world/robot/goal", t, (float(p[0]), float(p[1]), float(p[2])), GOAL_COLOUR, 0.08)

    def _plan(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses], dtype=np.float64)
        strips = [_xyz(xy, Z_ROBOT)] if len(xy) >= 2 else []
        return [View("world/robot/plan", (rr.LineStrips3D(strips, colors=_rgba(PLAN_COLOUR), radii=0.02),), t)]

    def _nav_status(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        names = ("IDLE", "PLANNING", "FOLLOWING", "RECOVERING", "SUCCEEDED", "FAILED", "CANCELLED")
        state = names[msg.state] if msg.state < len(names) else str(msg.state)
        line = f"goal {msg.goal_id}: {state}"
        if msg.failure:
            line += f" ({msg.failure})"
        if msg.recoveries:
            line += f", {msg.recoveries} recoveries"
        if msg.message:
            line += f": {msg.message}"
        level = "WARN" if state in ("FAILED", "RECOVERING") else "INFO"
        return [text("log/nav", t, line, level)]

    def _patrol_state(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        names = ("IDLE", "UNDOCKING", "PATROLLING", "RETURNING", "DOCKING", "PAUSED")
        state = names[msg.state] if msg.state < len(names) else str(msg.state)
        return [text("log/patrol", t, f"patrol {msg.patrol_id}: {state}"
                     f"{' (mapping)' if msg.mapping else ''}")]

    def _patrol_report(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        dur = messages.stamp_to_s(msg.end) - messages.stamp_to_s(msg.start)
        line = (f"patrol {msg.patrol_id} report: {dur:.0f} s, {msg.distance_m:.1f} m at "
                f"{msg.average_speed_mps:.2f} m/s, {msg.waypoints_visited} waypoints visited, "
                f"{msg.waypoints_missed} missed, {msg.recovery_events} recoveries, "
                f"{msg.planning_failures} planning failures; map {msg.map_used}")
        return [text("log/patrol", t, line, "WARN" if msg.waypoints_missed else "INFO")]

    def _map_events(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = self._stamp(msg, st)
        if t is None:
            return []
        verdict = "accepted" if msg.accepted else "REJECTED"
        line = (f"patrol map of {messages.stamp_to_s(msg.map_stamp):.0f} {verdict}: score "
                f"{msg.score:.3f} (unexplained {msg.unexplained:.3f}, missing {msg.missing:.3f}), "
                f"{msg.cells_observed} cells observed, {msg.maps_integrated} maps in the model"
                f"{'; ' + msg.reason if msg.reason else ''}")
        out = [text("log/map_events", t, line, "INFO" if msg.accepted else "WARN")]
        for name in ("score", "unexplained", "missing"):
            v = float(getattr(msg, name))
            if math.isfinite(v):
                out.append(scalar(f"map/{name}", t, v))
        return out

    def _rosout(self, msg: Any, _s: str, st: float | None) -> list[View]:
        t = messages.stamp_to_s(msg.stamp) if (msg.stamp.sec or msg.stamp.nanosec) else st
        if t is None:
            return []
        lv = min((k for k in ROS_TEXT_LEVEL if k >= msg.level), default=50)
        node = (msg.name or "unnamed").split(".")[0]
        safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in node)
        return [text(f"log/rosout/{safe}", t, f"[{msg.name}] {msg.msg}", ROS_TEXT_LEVEL[lv])]

