"""A straight move: onto the charger and off it, where a costmap cannot plan.

The charger is furniture: a costmap inflated by the robot's radius makes the dock pose
itself lethal (a SCITOS-G5 on its charger stands 8 cm from it), so a planner asked to
leave the dock fails ``start_occupied`` and one asked to reach it fails
``goal_occupied``, more so as soon as the pose estimate is a few centimetres off. Like
any docking routine, the last metre is therefore a straight move along the line from
where the robot is to the goal: forward or in reverse, whichever needs less turning,
with the heading and the lateral offset corrected on the way, then a turn on the spot to
the goal's heading. The live scan guards the way when moving forward (the laser looks
forward); backing onto the charger, the bumper does. A move that starts off the charger
ends the moment its contacts report the robot docked, wherever the pose estimate puts
it: the charger, not the map, says where the dock is to the last centimetre. A move onto
the charger that reaches the line's end by the estimate without contact goes on slowly
for up to ``contact_search_m`` (the estimate is a few centimetres off along a
featureless corridor), and fails ``no_contact`` if the charger still says nothing, so
that the caller tries again rather than counting a robot short of its contacts as
docked.

Poses are ``(x_m, y_m, yaw_rad)`` in the map frame; time is seconds of the caller's clock.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from planner.seams import Scan, step_time

__all__ = ["StraightMove", "StraightMoveConfig", "StraightStep"]

Pose2D = tuple[float, float, float]


@dataclass(frozen=True)
class StraightMoveConfig:
    """How a straight move drives.

    Attributes:
        speed_mps: cruise speed along the line (either direction).
        yaw_rate_radps: the fastest turn on the spot.
        min_yaw_rate_radps: the slowest turn on the spot. Turning on the spot is
            ``heading_gain`` times the error, kept between these two: a turn steered by
            a pose some hundreds of milliseconds old (a loaded machine, or faster than
            real time) overshoots by the lag times the rate, 14 degrees for 0.5 s at
            0.5 rad/s, enough to put the corridor's wall in an undock's way.
        position_tolerance_m, yaw_tolerance_rad: done within these of the goal.
        heading_gain: rad/s of turn per rad of heading error (plus the lateral term).
        lateral_gain: rad of heading correction per m off the line.
        dock_lateral_gain: the same onto the charger, whose axis the robot must meet
            within the contacts' heading tolerance in the last half metre: from 8 cm
            beside the axis and 0.4 m out, at 2 rad/m the robot seats 4 cm and 0.08 rad
            off it, at 5 rad/m under 1 cm and 0.03 rad (the unicycle of the tests).
        realign_rad: driving, a heading further than this from the one the steering
            wants stops the robot to turn on the spot first: the forward clearance check
            sweeps along the heading, and a robot that faces the wall beside the line
            would wait there for ever for the wall to go.
        max_lateral_error_m: further off the line than this, the move fails (``stuck``).
        clearance_m: moving forward, an obstacle in the swept corridor nearer than this
            beyond the robot's radius stops the robot.
        timeout_s: the move fails (``stuck``) if not done in this long.
        max_step_s: the timeout counts at most this much time per control step. A longer
            gap between two steps is a clock jump, not time spent driving: the
            simulator's warp while docked, with the goal sent on the new clock before
            the controller's clock has caught up.
        slow_down_m: within this of the goal the speed falls linearly to a third.
        seat_m: after the charger first reports contact, the robot goes on this far
            (slowly) to seat itself, rather than stop on the contacts' very edge. It
            stops there only while the contacts still report; a contact lost on the way
            is looked for up to ``contact_search_m`` further, then the move fails
            ``no_contact``.
        contact_search_m: a move onto the charger goes on this far past the line's end
            (slowly) looking for contact before it fails ``no_contact``.
    """

    speed_mps: float = 0.15
    yaw_rate_radps: float = 0.5
    min_yaw_rate_radps: float = 0.1
    position_tolerance_m: float = 0.03
    yaw_tolerance_rad: float = 0.05
    heading_gain: float = 1.5
    lateral_gain: float = 2.0
    dock_lateral_gain: float = 5.0
    realign_rad: float = 0.15
    max_lateral_error_m: float = 0.3
    clearance_m: float = 0.05
    timeout_s: float = 30.0
    max_step_s: float = 1.0
    slow_down_m: float = 0.2
    seat_m: float = 0.04
    contact_search_m: float = 0.25

    def __post_init__(self) -> None:
        for name in ("speed_mps", "yaw_rate_radps", "min_yaw_rate_radps",
                     "position_tolerance_m", "yaw_tolerance_rad", "heading_gain",
                     "realign_rad", "max_lateral_error_m", "timeout_s", "max_step_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if self.min_yaw_rate_radps > self.yaw_rate_radps:
            raise ValueError("min_yaw_rate_radps must not exceed yaw_rate_radps")
        if min(self.lateral_gain, self.dock_lateral_gain, self.clearance_m,
               self.slow_down_m, self.seat_m, self.contact_search_m) < 0:
            raise ValueError("lateral_gain, dock_lateral_gain, clearance_m, slow_down_m, "
                             "seat_m and contact_search_m must be >= 0")


class _Phase(enum.Enum):
    ALIGN = "align"
    DRIVE = "drive"
    SEARCH = "search"
    TURN = "turn"
    DONE = "done"


@dataclass(frozen=True)
class StraightStep:
    """One step's command (m/s, rad/s); ``done``; ``failure`` ("", ``stuck`` or
    ``no_contact``)."""

    v_mps: float
    w_radps: float
    done: bool = False
    failure: str = ""
    message: str = ""


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


class StraightMove:
    """Drive from ``start`` to ``goal`` along the line between them (see the module).

    Args:
        config: speeds, tolerances and limits.
        start, goal: poses (map frame).
        robot_radius_m: the round base's radius, for the forward clearance check.
        now_s: the time the move starts.
        onto_charger: the goal is the dock pose: the line is the charger's axis (through
            the goal, along its heading) rather than the line from ``start``, since the
            contacts close only within the charger's heading tolerance; and when the
            move starts off the charger and the base reports its contacts, it ends on
            contact (see the module).
    """

    def __init__(self, config: StraightMoveConfig, start: Pose2D, goal: Pose2D,
                 robot_radius_m: float, now_s: float, onto_charger: bool = False) -> None:
        self.config = config
        self.onto_charger = onto_charger
        self.start = start
        self.goal = goal
        self.radius_m = robot_radius_m
        self.started_s = now_s
        self._last_step_s = now_s
        self.elapsed_s = 0.0  # time spent on the move, clock jumps excluded
        self._started_docked: bool | None = None
        self._contact_at: Pose2D | None = None
        dx, dy = goal[0] - start[0], goal[1] - start[1]
        self._lateral_gain = config.lateral_gain
        if onto_charger:
            # Along the line from start, a start 8 cm beside the axis and 0.4 m short
            # arrives 11 degrees askew: at the edge of the contacts' tolerance. So the
            # line starts at start's projection on the axis, and the lateral
            # correction steers the robot onto it.
            c, s = math.cos(goal[2]), math.sin(goal[2])
            travel = dx * c + dy * s
            self.start = (goal[0] - travel * c, goal[1] - travel * s, start[2])
            dx, dy = travel * c, travel * s
            self._lateral_gain = config.dock_lateral_gain
        self.length_m = math.hypot(dx, dy)
        self.line_yaw = math.atan2(dy, dx) if self.length_m > 1e-9 else start[2]
        # Reverse when facing away from the goal saves a half turn on the spot.
        self.reverse = abs(_wrap(self.line_yaw - start[2])) > math.pi / 2
        self.phase = _Phase.TURN if self.length_m <= config.position_tolerance_m else _Phase.ALIGN

    def held_until(self, now_s: float) -> None:
        """The robot was held still from outside until ``now_s``: the time since the
        last step does not count towards the move's time limit."""
        self._last_step_s = max(self._last_step_s, now_s)

    def _seeks_contact(self, docked: bool | None) -> bool:
        return (self.onto_charger and docked is False and self._started_docked is False
                and self.config.contact_search_m > 0)

    def _turn(self, err: float) -> float:
        """The yaw rate (rad/s) that turns the robot on the spot through ``err`` rad."""
        cfg = self.config
        rate = min(cfg.yaw_rate_radps, max(cfg.min_yaw_rate_radps, cfg.heading_gain * abs(err)))
        return math.copysign(rate, err)

    def _drive_yaw(self) -> float:
        return _wrap(self.line_yaw + (math.pi if self.reverse else 0.0))

    def _steer_yaw(self, pose: Pose2D) -> float:
        """The heading that steers back onto the line. The same correction serves both
        directions: reversing, the robot moves opposite to its heading."""
        _, across = self._along_and_across(pose)
        return self._drive_yaw() - math.atan(self._lateral_gain * across)

    def _along_and_across(self, pose: Pose2D) -> tuple[float, float]:
        """Distance still to go along the line (m), and the signed offset left of it."""
        c, s = math.cos(self.line_yaw), math.sin(self.line_yaw)
        rx, ry = pose[0] - self.start[0], pose[1] - self.start[1]
        return self.length_m - (rx * c + ry * s), -rx * s + ry * c

    def _blocked(self, pose: Pose2D, remaining_m: float, scan: Scan | None) -> bool:
        if self.reverse or scan is None or remaining_m <= 0:
            return False
        r = np.asarray(scan.ranges_m, dtype=float)
        ok = np.isfinite(r) & (r > scan.range_min_m)
        if not ok.any():
            return False
        lx, ly, lyaw = scan.laser_pose
        a = np.asarray(scan.angles_rad, dtype=float)[ok] + lyaw
        # Hit points in base_link, then their distance along and across the heading.
        x = lx + r[ok] * np.cos(a)
        y = ly + r[ok] * np.sin(a)
        width = self.radius_m + self.config.clearance_m
        ahead = (x > 0) & (x < remaining_m + width) & (np.abs(y) < width)
        return bool(ahead.any())

    def step(self, pose: Pose2D, now_s: float, scan: Scan | None = None,
             docked: bool | None = None) -> StraightStep:
        """One control step; ``docked`` is the charger contacts' report (None: unknown)."""
        cfg = self.config
        if self.phase is _Phase.DONE:
            return StraightStep(0.0, 0.0, done=True)
        self.elapsed_s += step_time(now_s, self._last_step_s, cfg.max_step_s)
        self._last_step_s = now_s
        if self._started_docked is None and docked is not None:
            self._started_docked = docked
        if docked and self._started_docked is False and self._contact_at is None:
            self._contact_at = pose
        if self._contact_at is not None:
            moved = math.hypot(pose[0] - self._contact_at[0], pose[1] - self._contact_at[1])
            remaining, _ = self._along_and_across(pose)
            if docked and (moved >= cfg.seat_m or remaining <= cfg.position_tolerance_m):
                self.phase = _Phase.DONE
                return StraightStep(0.0, 0.0, done=True,
                                    message="docked: the charger reports contact")
            if not docked and moved >= cfg.seat_m + cfg.contact_search_m:
                return StraightStep(0.0, 0.0, failure="no_contact",
                                    message=f"the charger's contact was lost within "
                                            f"{moved:.2f} m of where it closed")
            speed = cfg.speed_mps / 3.0
            err = _wrap(self._steer_yaw(pose) - pose[2])
            w = max(-cfg.yaw_rate_radps, min(cfg.yaw_rate_radps, cfg.heading_gain * err))
            return StraightStep(-speed if self.reverse else speed, w,
                                message="seating on the charger" if docked
                                else "the charger's contact was lost: looking for it")
        if self.elapsed_s > cfg.timeout_s:
            return StraightStep(0.0, 0.0, failure="stuck",
                                message=f"straight move not done in {cfg.timeout_s:.0f} s")
        if self.phase in (_Phase.ALIGN, _Phase.DRIVE):
            _, across = self._along_and_across(pose)
            if abs(across) > cfg.max_lateral_error_m:
                return StraightStep(0.0, 0.0, failure="stuck",
                                    message=f"{abs(across):.2f} m off the straight line")
        if self.phase is _Phase.ALIGN:
            err = _wrap(self._steer_yaw(pose) - pose[2])
            if abs(err) <= cfg.yaw_tolerance_rad:
                self.phase = _Phase.DRIVE
            else:
                return StraightStep(0.0, self._turn(err), message="aligning with the line")
        if self.phase is _Phase.DRIVE:
            remaining, _ = self._along_and_across(pose)
            err = _wrap(self._steer_yaw(pose) - pose[2])
            if remaining <= cfg.position_tolerance_m:
                self.phase = _Phase.SEARCH if self._seeks_contact(docked) else _Phase.TURN
            elif abs(err) > cfg.realign_rad:
                return StraightStep(0.0, self._turn(err), message="turning back to the line")
            elif self._blocked(pose, remaining, scan):
                return StraightStep(0.0, 0.0, message="waiting: something is in the way")
            else:
                direction = -1.0 if self.reverse else 1.0
                speed = cfg.speed_mps
                if cfg.slow_down_m > 0 and remaining < cfg.slow_down_m:
                    speed *= 1.0 / 3.0 + (2.0 / 3.0) * remaining / cfg.slow_down_m
                w = max(-cfg.yaw_rate_radps, min(cfg.yaw_rate_radps, cfg.heading_gain * err))
                return StraightStep(direction * speed, w, message="driving straight")
        if self.phase is _Phase.SEARCH:
            remaining, _ = self._along_and_across(pose)
            if -remaining >= cfg.contact_search_m:
                return StraightStep(0.0, 0.0, failure="no_contact",
                                    message=f"no charger contact {cfg.contact_search_m:.2f} m "
                                            "past the dock pose")
            speed = cfg.speed_mps / 3.0
            return StraightStep(-speed if self.reverse else speed, 0.0,
                                message="looking for the charger's contacts")
        err = _wrap(self.goal[2] - pose[2])
        if abs(err) <= cfg.yaw_tolerance_rad:
            self.phase = _Phase.DONE
            return StraightStep(0.0, 0.0, done=True, message="arrived")
        return StraightStep(0.0, self._turn(err), message="turning to the goal's heading")
