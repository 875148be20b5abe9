"""Pacing the simulated robot against a wall clock: the sim node's decisions, pure.

:class:`SimRunner` takes the wall time of each tick and advances a
:class:`~drivers.sim.robot.SimulatedRobot` to the sim time ``real_time_factor`` asks for.
When the simulation cannot keep up (more than ``max_lag_s`` behind) it re-anchors the
wall-to-sim mapping and runs as fast as it can, rather than spiral into ever longer
ticks. With ``max_stack_lag_s``, it also waits for the stack: once the sim clock is that
far ahead of the newest stamp the stack has answered with (the localiser's pose,
:meth:`SimRunner.stack_answered`), it slows to ``lagging_real_time_factor`` (real time)
until the stack catches up. A node that a busy machine stalls for a wall second then
misses a second of the robot's motion, as on the robot, not ``real_time_factor``
seconds. The clock slows rather than stops, so that the emulated devices keep streaming
and no driver watchdog sees them fall silent. A stack that has not answered for
``stack_silent_wall_s`` is not waited for (it may have died, or not started).
It also decides the warps (the world jumps ahead while the robot idles on the
dock), the laser's fault injection (drop its clients every ``laser_drop_period_s``) and
when to report the achieved real-time factor. The caller applies the outputs.

Time: ``wall_s`` is monotonic seconds; everything else is sim time (Unix s).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.sim.robot import SimulatedRobot

__all__ = ["RunnerConfig", "SimRunner", "Tick"]


@dataclass(frozen=True)
class RunnerConfig:
    """How to pace the simulation.

    Attributes:
        real_time_factor: sim seconds per wall second.
        warp_when_docked_s: jump this far ahead when docked and idle (0: never).
        warp_idle_s: sim seconds of docked idleness before a warp.
        warp_idle_wall_s: and at least this many wall seconds of it: fast enough, 20 sim
            seconds are a moment in which a loaded machine's planner has not yet
            answered the goal that is to take the robot off the dock.
        warp_align_s: when > 0, a warp ends at the next multiple of this in the world's
            local time (at most ``warp_when_docked_s`` ahead), so that a patrol scheduled
            on the hour starts on the hour.
        warp_hours: when given, a warp ends at the next of these local hours of the day
            (at most ``warp_when_docked_s`` ahead): the patrol schedule's, so that a night
            passes in one jump.
        laser_drop_period_s: sim seconds between laser client drops (0: never).
        report_period_s: wall seconds between real-time-factor reports.
        max_lag_s: sim seconds behind schedule after which the schedule is re-anchored.
        max_advance_s: sim seconds one tick may advance at most.
        max_stack_lag_s: sim seconds the clock may run ahead of the stack's newest answer
            at full rate (0: it does not wait for the stack).
        lagging_real_time_factor: the clock's rate while the stack lags that far (the
            schedule's where that is slower).
        stack_silent_wall_s: wall seconds without an answer after which the stack is no
            longer waited for.
    """

    real_time_factor: float = 1.0
    warp_when_docked_s: float = 0.0
    warp_idle_s: float = 60.0
    warp_idle_wall_s: float = 0.0
    warp_align_s: float = 0.0
    warp_hours: tuple[float, ...] = ()
    laser_drop_period_s: float = 0.0
    report_period_s: float = 10.0
    max_lag_s: float = 1.0
    max_advance_s: float = 5.0
    max_stack_lag_s: float = 0.0
    lagging_real_time_factor: float = 1.0
    stack_silent_wall_s: float = 3.0

    def __post_init__(self) -> None:
        if not self.real_time_factor > 0:
            raise ValueError("real_time_factor must be positive")
        if (self.max_stack_lag_s < 0 or not self.stack_silent_wall_s > 0
                or not self.lagging_real_time_factor > 0):
            raise ValueError("max_stack_lag_s must be >= 0, stack_silent_wall_s and "
                             "lagging_real_time_factor > 0")
        if min(self.warp_when_docked_s, self.laser_drop_period_s, self.warp_align_s,
               self.warp_idle_wall_s) < 0:
            raise ValueError("warp_when_docked_s, warp_idle_wall_s, warp_align_s and "
                             "laser_drop_period_s must be >= 0")


@dataclass(frozen=True)
class Tick:
    """One tick's outcome: the sim time reached and what the caller should do."""

    t_s: float
    warped_s: float = 0.0
    drop_laser: bool = False
    #: ``(sim time, achieved real-time factor)`` when a report is due.
    report: tuple[float, float] | None = None


class SimRunner:
    """Advance ``robot`` on each :meth:`tick`; starts the schedule at ``wall_s``."""

    def __init__(self, robot: SimulatedRobot, cfg: RunnerConfig, wall_s: float) -> None:
        self.robot = robot
        self.cfg = cfg
        self._wall0, self._sim0 = wall_s, robot.t_s
        self._report_at = wall_s + cfg.report_period_s
        self._report_sim, self._report_wall = robot.t_s, wall_s
        self._idle_since: float | None = None
        self._idle_since_wall: float | None = None
        #: Set from outside while the robot is busy though standing on the dock (a
        #: patrol under way that has not yet moved it): no warp then.
        self.hold_warps = False
        self._next_drop = (robot.t_s + cfg.laser_drop_period_s
                           if cfg.laser_drop_period_s > 0 else None)
        self._max_steps = max(1, int(cfg.max_advance_s / robot.step_s))
        self.warps = 0
        self._answer_t: float | None = None
        self._answer_wall = -float("inf")
        self._answers_from = -float("inf")
        #: Times, and wall seconds for which, the clock slowed for the stack.
        self.slowed = 0
        self.slowed_wall_s = 0.0
        self._slowed_since: float | None = None
        self._last_wall = wall_s
        #: While the stack lags: the sim time the slowed clock has reached (it moves on
        #: by less than a physics step a tick, which a target of ``t_s + dt`` would lose).
        self._slow_t: float | None = None

    def stack_answered(self, t_s: float, wall_s: float) -> None:
        """The stack answered with a message stamped ``t_s`` (sim time), received at
        ``wall_s``. Stamps older than one already seen, or from before the last warp,
        are ignored."""
        if t_s < self._answers_from:
            return
        if self._answer_t is None or t_s > self._answer_t:
            self._answer_t = t_s
        self._answer_wall = wall_s

    def _stack_limit(self, wall_s: float) -> float | None:
        """The sim time the clock may reach now, or None when the stack is not waited
        for."""
        cfg = self.cfg
        if (cfg.max_stack_lag_s <= 0 or self._answer_t is None
                or wall_s - self._answer_wall > cfg.stack_silent_wall_s):
            return None
        return self._answer_t + cfg.max_stack_lag_s

    def tick(self, wall_s: float) -> Tick:
        r, cfg = self.robot, self.cfg
        target = self._sim0 + (wall_s - self._wall0) * cfg.real_time_factor
        limit = self._stack_limit(wall_s)
        if limit is not None and limit < target:
            self._note_slowed(wall_s)
            dt = max(0.0, wall_s - self._last_wall) * cfg.lagging_real_time_factor
            self._slow_t = max(limit, (r.t_s if self._slow_t is None else self._slow_t) + dt)
            r.advance_to(min(target, self._slow_t), max_steps=self._max_steps)
            self._wall0, self._sim0 = wall_s, r.t_s  # full rate resumes from here
        else:
            self._slowed_since = self._slow_t = None
            r.advance_to(target, max_steps=self._max_steps)
        if target - r.t_s > cfg.max_lag_s:
            # Behind schedule: start afresh rather than rush through the backlog.
            self._wall0, self._sim0 = wall_s, r.t_s
        self._last_wall = wall_s
        warped = self._maybe_warp(wall_s)
        self._sim0 += warped
        if warped:
            # An answer from before the jump says nothing about keeping up after it.
            self._answer_t, self._answers_from = None, r.t_s
        drop = False
        if self._next_drop is not None and r.t_s >= self._next_drop:
            drop = True
            self._next_drop = r.t_s + cfg.laser_drop_period_s
        report = None
        if wall_s >= self._report_at:
            rtf = (r.t_s - self._report_sim) / (wall_s - self._report_wall)
            report = (r.t_s, rtf)
            self._report_at = wall_s + cfg.report_period_s
            self._report_sim, self._report_wall = r.t_s, wall_s
        return Tick(r.t_s, warped, drop, report)

    def _note_slowed(self, wall_s: float) -> None:
        if self._slowed_since is None:
            self.slowed += 1
        else:
            self.slowed_wall_s += wall_s - self._slowed_since
        self._slowed_since = wall_s

    def _maybe_warp(self, wall_s: float) -> float:
        cfg, r = self.cfg, self.robot
        if cfg.warp_when_docked_s <= 0:
            return 0.0
        if self.hold_warps or not r.docked_idle():
            self._idle_since = self._idle_since_wall = None
            return 0.0
        if self._idle_since is None or self._idle_since_wall is None:
            self._idle_since, self._idle_since_wall = r.t_s, wall_s
        if (r.t_s - self._idle_since < cfg.warp_idle_s
                or wall_s - self._idle_since_wall < cfg.warp_idle_wall_s):
            return 0.0
        jump = cfg.warp_when_docked_s
        if cfg.warp_hours:
            local = r.t_s + r.world.utc_offset_s
            day = local % 86400.0
            ahead = [(h * 3600.0 - day) % 86400.0 for h in cfg.warp_hours]
            jump = min(jump, min(a for a in ahead if a > 1e-6) if any(a > 1e-6 for a in ahead)
                       else 86400.0)
        elif cfg.warp_align_s > 0:
            local = r.t_s + r.world.utc_offset_s
            to_boundary = cfg.warp_align_s - (local % cfg.warp_align_s)
            jump = min(jump, to_boundary)
        if jump <= 0 or not r.warp(jump):
            return 0.0
        self.warps += 1
        self._idle_since, self._idle_since_wall = r.t_s, wall_s
        return jump
