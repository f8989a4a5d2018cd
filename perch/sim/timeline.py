"""The scenario's timeline: its commands sent as a ground station would, its phases and
its end condition.

:class:`Timeline` is the part of the simulation loop (:mod:`perch.sim.loop`) that, at
every control step, tracks whether the last TakeOff / GoTo target holds (what
``when: reached`` waits for), fires the entries whose trigger holds (a refused
command is resent every ``retry_s``), starts the robot when an entry says so and
tells when the scenario's ``end`` holds. Its events and phases go to the run's
records (:class:`perch.sim.records.SimRecords`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from perch.geometry import wrap_angle
from perch.messages import PoseEstimate, VehicleStatus
from perch.mission.commands import Command, GoTo, Land, TakeOff
from perch.mission.controller import HighLevelController
from perch.sim.pipeline import EPS_S
from perch.sim.records import SimRecords
from perch.sim.results import Phase
from perch.sim.robot import Robot
from perch.sim.scenario import Action, Condition, Scenario, TimelineEntry, Trigger
from perch.sim.world import World

__all__ = ["Timeline"]


class Timeline:
    """The scenario's timeline and end condition, stepped at every control step.

    scenario : its ``timeline``, ``end`` and ``reach`` (``at_s`` counts from :attr:`t0_s`).
    controller : what the commands are sent to.
    world : its robot is started (replaced) by a ``start_robot`` entry.
    records : events and phases go there (a Land also ends the detection window).
    climbed : the take-off climb is over (what ``reached`` needs besides the height).
    """

    def __init__(self, scenario: Scenario, controller: HighLevelController, world: World,
                 records: SimRecords, climbed: Callable[[], bool]) -> None:
        self.scenario = scenario
        self.controller = controller
        self.world = world
        self.records = records
        self.climbed = climbed
        #: False: the entries are not fired (a live run directed only from the ground station).
        self.enabled = True
        self.robot_started = not scenario.starts_robot_on_timeline
        self.next_entry = 0
        self.armed_at: float | None = None  # when the current entry's trigger first held
        self.retry_at: float | None = None  # when to resend the current entry's command
        self.refusals = 0  # how often the current entry's command was refused
        #: The label of the last labelled entry fired (the log's ``phase``).
        self.phase = ""
        self.target: Command | None = None
        self.last_command: Command | None = None
        #: The yaw of the last GoTo accepted (rad in p): the touchdown yaw error's reference.
        self.landing_yaw: float | None = None
        #: When a Land command was accepted (s), or None.
        self.land_command_t: float | None = None
        self.reached_since: float | None = None
        #: The vehicle has been in the air (an airborne start counts).
        self.flown = scenario.vehicle.airborne
        self.end_armed_at: float | None = None
        #: The scenario's end condition held (the run ended by it).
        self.end_reached = False
        #: The scenario's time origin on the loop's clock: ``at_s`` counts from it.
        self.t0_s = 0.0

    # -- every control step ----------------------------------------------------------------------

    def step(self, t: float, status: VehicleStatus, newest: PoseEstimate | None) -> None:
        """Before the controller's step at ``t``: what ``reached`` sees, then fire the
        entries due (if :attr:`enabled`)."""
        if status.in_air:
            self.flown = True
        self.update_reached(t, status, newest)
        if self.enabled:
            self.run(t, status)

    def condition(self, when: Condition, t: float, status: VehicleStatus) -> bool:
        if when is Condition.LANDED:
            return self.flown and status.landed
        if when is Condition.ROBOT_DONE:
            robot = self.world.robot
            return (self.robot_started and robot.done and abs(robot.speed_m_s) < 1e-3
                    and abs(robot.yaw_rate_rad_s) < 1e-3)
        return self.reached_since is not None and \
            t - self.reached_since >= self.scenario.reach.dwell_s - EPS_S

    def update_reached(self, t: float, status: VehicleStatus,
                       newest: PoseEstimate | None) -> None:
        """Track whether the last TakeOff / GoTo target holds (what REACHED waits for)."""
        reach = self.scenario.reach
        ok = False
        target = self.target
        if target is None:
            ok = True
        elif isinstance(target, TakeOff):
            ok = (status.in_air and status.altitude_m is not None
                  and abs(status.altitude_m - target.height_m) <= reach.z_m
                  and self.climbed())
        elif isinstance(target, GoTo) and newest is not None and t - newest.t_s <= 0.5:
            u, sp = newest.uav_in_pattern, target.setpoint
            ok = (math.hypot(u.x_m - sp.x_m, u.y_m - sp.y_m) <= reach.xy_m
                  and abs(u.z_m - sp.z_m) <= reach.z_m
                  and abs(float(wrap_angle(u.yaw_rad - sp.yaw_rad))) <= reach.yaw_rad)
        if not ok:
            self.reached_since = None
        elif self.reached_since is None:
            self.reached_since = t

    def trigger_holds(self, trigger: Trigger, t: float, status: VehicleStatus,
                      armed_at: float | None) -> tuple[bool, float | None]:
        """(fire now, when the trigger first held)."""
        if armed_at is None:
            if trigger.at_s is not None:
                held = t >= trigger.at_s + self.t0_s - EPS_S
            elif trigger.when is not None:
                held = self.condition(trigger.when, t, status)
            else:
                held = True
            if not held:
                return False, None
            armed_at = t
        return t >= armed_at + trigger.delay_s - EPS_S, armed_at

    def run(self, t: float, status: VehicleStatus) -> None:
        """Fire the entries due at ``t``, in order (a refused command is retried)."""
        entries = self.scenario.timeline
        while self.next_entry < len(entries):
            entry = entries[self.next_entry]
            if self.retry_at is not None:
                if t < self.retry_at - EPS_S:
                    return
                self.retry_at = None
            else:
                fire, self.armed_at = self.trigger_holds(entry.trigger, t, status,
                                                         self.armed_at)
                if not fire:
                    return
            if not self.fire(entry, t):
                self.retry_at = t + entry.retry_s
                return
            self.next_entry += 1
            self.armed_at = None

    def fire(self, entry: TimelineEntry, t: float) -> bool:
        """Carry out ``entry``; False if its command was refused and is to be retried."""
        records = self.records
        if entry.command is not None:
            result = self.controller.command(entry.command, t)
            verdict = "accepted" if result.accepted else "refused"
            reason = f" ({result.reason})" if result.reason else ""
            retry = not result.accepted and entry.retry_s > 0
            if result.accepted or self.refusals == 0:
                again = f"; resent every {entry.retry_s:g} s until accepted" if retry else ""
                tries = f" after {self.refusals + 1} tries" if self.refusals else ""
                records.event("timeline", f"{entry.describe()}: {verdict}{tries}{reason}{again}")
            if retry:
                self.refusals += 1
                return False
            self.refusals = 0
            if result.accepted:
                self.command_accepted(entry.command, t)
                if isinstance(entry.command, Land):
                    records.close_window(t)
        elif entry.action is Action.START_ROBOT:
            self.start_robot(t)
            records.event("timeline", entry.describe())
        else:
            records.event("timeline", entry.describe())
        if entry.label:
            self.phase = entry.label
        records.phases.append(Phase(t, entry.label, entry.describe()))
        return True

    def command_accepted(self, command: Command, t: float) -> None:
        """Bookkeeping of a command the controller accepted at ``t`` (from the timeline or
        from a ground station): the target ``reached`` waits for, the landing yaw, the
        Land time."""
        self.last_command = command
        if isinstance(command, TakeOff | GoTo):
            self.target = command
            self.reached_since = None
        if isinstance(command, GoTo):
            self.landing_yaw = command.setpoint.yaw_rad
        if isinstance(command, Land):
            self.land_command_t = t

    def start_robot(self, t: float) -> None:
        """Start the robot's motion (its segments from now on), once."""
        if self.robot_started:
            return
        old = self.world.robot
        s = old.state
        self.world.robot = Robot(old.config, self.world.dt_s, self.scenario.robot.segments,
                                 s.x_m, s.y_m, s.heading_rad, t_s=old.t_s)
        self.robot_started = True

    def finished(self, t: float, status: VehicleStatus) -> bool:
        """The scenario's end condition holds at ``t`` (checked once the timeline is done)."""
        end = self.scenario.end
        if end is None or self.next_entry < len(self.scenario.timeline):
            return False
        fire, self.end_armed_at = self.trigger_holds(end, t, status, self.end_armed_at)
        self.end_reached = self.end_reached or fire
        return fire
