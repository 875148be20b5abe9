"""Watching a running stack from outside, as any Zenoh client could.

:class:`StackObserver` subscribes to the keys a person watching the robot would: the
clock, the ground truth (simulation only), the localiser's pose, the patrol state and
reports, the map server's events, the navigator's status and the base's state. It
measures what the stack itself cannot be trusted to say: the localisation error against
ground truth, matched by stamp (:func:`fremen.localisation.evaluation.pose_errors`), the real-time factor the whole stack
achieves, and every contact the bumper reports (:class:`Bump`), which no patrol report
counts. Nothing here feeds back into the stack.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import zenoh

from fremen.localisation.evaluation import pose_errors
from nodes.runtime import keys, messages

FloatArray = npt.NDArray[np.float64]
#: Faster than this (sim s per wall s) between two clock samples is a warp, not a pace.
MAX_PACE = 200.0


@dataclass
class PatrolWindow:
    """One patrol as the observer saw it: its id and start; its end once idle again."""

    patrol_id: int
    start_s: float
    end_s: float | None = None


@dataclass
class _Series:
    t: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)

    def add(self, t: float, x: float, y: float, yaw: float = math.nan) -> None:
        if self.t and t < self.t[-1]:  # out of order: keep the series sorted
            i = bisect.bisect_right(self.t, t)
            self.t.insert(i, t)
            self.xy.insert(i, (x, y))
            self.yaw.insert(i, yaw)
        else:
            self.t.append(t)
            self.xy.append((x, y))
            self.yaw.append(yaw)

    def arrays(self, t0: float = -np.inf, t1: float = np.inf) -> tuple[FloatArray, FloatArray]:
        a = bisect.bisect_left(self.t, t0)
        b = bisect.bisect_right(self.t, t1)
        t = np.asarray(self.t[a:b], dtype=float)
        xy = np.asarray(self.xy[a:b], dtype=float).reshape(-1, 2)
        return t, xy

    def nearest(self, t: float, max_gap_s: float) -> tuple[float, float, float] | None:
        """(x, y, yaw) of the sample nearest in stamp to ``t``, within ``max_gap_s``."""
        a = bisect.bisect_left(self.t, t - max_gap_s)
        b = bisect.bisect_right(self.t, t + max_gap_s)
        if a >= b:
            return None
        k = min(range(a, b), key=lambda i: abs(self.t[i] - t))
        return self.xy[k][0], self.xy[k][1], self.yaw[k]


@dataclass(frozen=True)
class Bump:
    """One contact: the bumper's onset (s, the base state's stamp), the patrol's phase
    then (``PatrolState.state``: 0 idle, 1 undocking, 2 patrolling, 3 returning, 4
    docking, 5 paused) and the ground-truth position there (m, map frame; NaN without
    one within a second)."""

    t_s: float
    phase: int
    x_m: float
    y_m: float


class BumpLog:
    """The contacts of a stream of base states: a bump is a change from released to
    pressed, so a contact latched for a minute is one bump, however often the base
    repeats its state; a first state that is pressed is one too."""

    def __init__(self) -> None:
        self._pressed = False
        self.onsets: list[tuple[float, int]] = []  # (onset s, phase)

    def on_state(self, t_s: float, pressed: bool, phase: int) -> None:
        if pressed and not self._pressed:
            self.onsets.append((t_s, phase))
        self._pressed = pressed


class StackObserver:
    """Subscribes on ``session`` to namespace ``ns`` and keeps what it saw.

    All state is guarded by one lock; the public accessors copy.
    """

    def __init__(self, session: zenoh.Session, ns: str) -> None:
        self.ns = ns
        self._lock = threading.Lock()
        self.sim_time: float | None = None
        self._rtf_samples: list[tuple[float, float]] = []  # (wall, sim)
        self._gt = _Series()
        self._poses = _Series()
        self.patrols: list[PatrolWindow] = []
        self.reports: list[Any] = []
        self.events: list[Any] = []
        #: Every goal sent: (goal id, stamp s, x m, y m, frame), in order.
        self.goals: list[tuple[str, float, float, float, str]] = []
        #: Each goal's first terminal status: goal id -> (state, failure, recoveries, s).
        self.goal_ends: dict[str, tuple[int, str, int, float]] = {}
        self.battery: float | None = None
        #: The patrol maps seen: (stamp s, cells (H, W) int8), in order.
        self.patrol_maps: list[tuple[float, npt.NDArray[np.int8]]] = []
        self._phase = 0  # the last patrol state seen
        self._bumps = BumpLog()
        self._subs = [
            session.declare_subscriber(keys.PATROL_MAP.key(ns),
                                       self._wrap(keys.PATROL_MAP, self._patrol_map)),
            session.declare_subscriber(keys.CLOCK.key(ns), self._wrap(keys.CLOCK, self._clock)),
            session.declare_subscriber(keys.GROUND_TRUTH.key(ns),
                                       self._wrap(keys.GROUND_TRUTH, self._truth)),
            session.declare_subscriber(keys.POSE.key(ns), self._wrap(keys.POSE, self._pose)),
            session.declare_subscriber(keys.PATROL_STATE.key(ns),
                                       self._wrap(keys.PATROL_STATE, self._state)),
            session.declare_subscriber(keys.PATROL_REPORT.key(ns),
                                       self._wrap(keys.PATROL_REPORT, self._report)),
            session.declare_subscriber(keys.MAP_EVENTS.key(ns),
                                       self._wrap(keys.MAP_EVENTS, self._event)),
            session.declare_subscriber(keys.NAV_STATUS.key(ns),
                                       self._wrap(keys.NAV_STATUS, self._nav)),
            session.declare_subscriber(keys.BATTERY.key(ns),
                                       self._wrap(keys.BATTERY, self._battery)),
            session.declare_subscriber(keys.GOAL.key(ns), self._wrap(keys.GOAL, self._goal)),
            session.declare_subscriber(keys.BASE_STATE.key(ns),
                                       self._wrap(keys.BASE_STATE, self._base)),
        ]
        self.decode_errors = 0

    def _wrap(self, topic: keys.Topic, fn: Any) -> Any:
        def on_sample(sample: Any) -> None:
            try:
                msg = messages.decode(sample.payload.to_bytes(), topic.msgtype)
            except messages.MessageError:
                self.decode_errors += 1
                return
            with self._lock:
                fn(msg)

        return on_sample

    # ---------------------------------------------------------------- handlers (locked)
    def _clock(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.clock)
        self.sim_time = t
        wall = time.monotonic()
        if not self._rtf_samples or wall - self._rtf_samples[-1][0] >= 0.5:
            self._rtf_samples.append((wall, t))

    def _truth(self, msg: Any) -> None:
        p = msg.pose.position
        self._gt.add(messages.stamp_to_s(msg.header.stamp), float(p.x), float(p.y),
                     messages.yaw_of(msg.pose.orientation))

    def _pose(self, msg: Any) -> None:
        p = msg.pose.pose.position
        self._poses.add(messages.stamp_to_s(msg.header.stamp), float(p.x), float(p.y))

    def _state(self, msg: Any) -> None:
        t = messages.stamp_to_s(msg.header.stamp)
        pid = int(msg.patrol_id)
        self._phase = int(msg.state)
        active = self._phase != 0
        last = self.patrols[-1] if self.patrols else None
        if active and (last is None or last.patrol_id != pid):
            self.patrols.append(PatrolWindow(pid, t))
        elif not active and last is not None and last.end_s is None:
            last.end_s = t

    def _report(self, msg: Any) -> None:
        if not any(r.patrol_id == msg.patrol_id for r in self.reports):
            self.reports.append(msg)

    def _patrol_map(self, msg: Any) -> None:
        try:
            cells, _, _, t = messages.grid_of(msg)
        except messages.MessageError:
            self.decode_errors += 1
            return
        if not any(t == old for old, _ in self.patrol_maps):
            self.patrol_maps.append((t, cells.copy()))

    def maps(self) -> list[tuple[float, npt.NDArray[np.int8]]]:
        """The patrol maps seen so far, (stamp s, cells), in order."""
        with self._lock:
            return list(self.patrol_maps)

    def observed(self) -> npt.NDArray[np.bool_] | None:
        """Cells any patrol map has observed (known), or None before the first."""
        maps = [c for _, c in self.maps()]
        if not maps:
            return None
        out = np.zeros(maps[0].shape, dtype=bool)
        for c in maps:
            if c.shape == out.shape:
                out |= c >= 0
        return out

    def _event(self, msg: Any) -> None:
        self.events.append(msg)

    def _nav(self, msg: Any) -> None:
        state = int(msg.state)
        if state in (4, 5, 6) and str(msg.goal_id) not in self.goal_ends:
            self.goal_ends[str(msg.goal_id)] = (state, str(msg.failure), int(msg.recoveries),
                                                messages.stamp_to_s(msg.header.stamp))

    def _goal(self, msg: Any) -> None:
        p = msg.pose.position
        self.goals.append((messages.goal_id_of(msg), messages.stamp_to_s(msg.header.stamp),
                           float(p.x), float(p.y), str(msg.header.frame_id)))

    def _battery(self, msg: Any) -> None:
        self.battery = float(msg.percentage)

    def _base(self, msg: Any) -> None:
        self._bumps.on_state(messages.stamp_to_s(msg.header.stamp), bool(msg.bumper),
                             self._phase)

    # ---------------------------------------------------------------- queries
    def real_time_factor(self, window_s: float | None = None) -> float:
        """Sim seconds per wall second over the last ``window_s`` of wall time (None: the
        whole session), leaving out the intervals in which the sim warped: the pace of the
        stack while the robot runs."""
        with self._lock:
            samples = list(self._rtf_samples)
        if window_s is not None and samples:
            samples = [s for s in samples if s[0] >= samples[-1][0] - window_s]
        sim = wall = 0.0
        for (w0, s0), (w1, s1) in zip(samples, samples[1:], strict=False):
            dw, ds = w1 - w0, s1 - s0
            if dw <= 0 or ds < 0 or ds > MAX_PACE * dw:
                continue
            sim += ds
            wall += dw
        return sim / wall if wall > 0 else float("nan")

    def errors_between(self, t0: float, t1: float) -> FloatArray:
        """Localisation errors (m) of every pose stamped within [t0, t1]."""
        with self._lock:
            pt, pxy = self._poses.arrays(t0, t1)
            gt, gxy = self._gt.arrays(t0 - 1.0, t1 + 1.0)
        return pose_errors(pt, pxy, gt, gxy)

    def truth_at(self, t: float, max_gap_s: float = 1.0) -> tuple[float, float] | None:
        """The ground-truth position (m, map frame) nearest in stamp to ``t``, if one lies
        within ``max_gap_s``."""
        p = self.truth_pose_at(t, max_gap_s)
        return None if p is None else (p[0], p[1])

    def truth_pose_at(self, t: float, max_gap_s: float = 1.0) -> tuple[float, float, float] | None:
        """The ground-truth pose (x m, y m, yaw rad; map frame) nearest in stamp to
        ``t``, if one lies within ``max_gap_s``."""
        with self._lock:
            return self._gt.nearest(t, max_gap_s)

    def goal_outcomes(self) -> list[tuple[tuple[str, float, float, float, str],
                                          tuple[int, str, int, float] | None]]:
        """Every goal with its first terminal status (None: none seen)."""
        with self._lock:
            return [(g, self.goal_ends.get(g[0])) for g in self.goals]

    def bumps(self, t0: float = -math.inf, t1: float = math.inf) -> list[Bump]:
        """The contacts whose onset lies within [t0, t1] (s), in order."""
        with self._lock:
            out = []
            for t, phase in self._bumps.onsets:
                if t0 <= t <= t1:
                    p = self._gt.nearest(t, 1.0)
                    out.append(Bump(t, phase, *(p[:2] if p else (math.nan, math.nan))))
            return out

    def snapshot(self) -> tuple[list[PatrolWindow], list[Any], list[Any]]:
        with self._lock:
            return ([PatrolWindow(p.patrol_id, p.start_s, p.end_s) for p in self.patrols],
                    list(self.reports), list(self.events))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
