"""``ReactiveExpert``: the scripted expert's plans as a feedback law on the observation, the teacher for cloning.

:class:`~agents.scripted.ScriptedExpert` runs each plan as a generator: it
waits in a phase until a condition holds, counts steps, times out and retries.
Where it has got to is state the observation does not show, so two nearly
identical observations can get opposite actions (still approaching or already
descending; descending or closing; a retry's rise or a first descent), and a
memoryless policy cloned from it averages them away and stalls. DAgger makes
it worse: the expert labels the learner's states from *its own* phase, which
follows the learner's trajectory, not what the learner now sees.

This expert keeps the same geometry (:class:`~agents.scripted.ExpertConfig`,
grasp heights, grip headings, transit and release heights) and decides every
step afresh from the observation alone (robot with the controller's targets,
objects with their accumulated turns, decoded command):

========  ==================================================================
pick      held -> lift and hold; closing (gripper commanded shut) on the
          object -> keep closing; at the grasp pose -> close; above the
          object with the wrist lined up -> descend; low and off to the
          side -> rise first; else approach above it
move      in the container -> let go and rise; held over the container ->
          lower to the release height, then open; held elsewhere -> rise to
          transit height, then carry; not held -> grasp (as pick)
place     as move (its episodes start with the object in the hand)
goto      track the target, as the scripted expert does
rotate    turned far enough -> set down, let go, rise; held -> lift 1 cm,
          then turn the wrist clockwise; not held -> grasp with the wrist
          room the remaining turn needs
========  ==================================================================

Its action is therefore a function of the observation (the tests check it).
It succeeds about as often as the scripted expert (``python bench/scripted.py
--policy reactive``; figures in ``docs/baselines/README.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from navir_avsr.lang.grammar import OBJECTS, Command
from navir_env.api import CONTAINER_SPECS, MAX_OPENING, OBJECT_SPECS, TABLE_TOP

from .scripted import CLOSED, OPEN, ScriptedExpert, Waypoint

__all__ = ["ReactiveExpert"]


class ReactiveExpert(ScriptedExpert):
    """The scripted expert's plans as a function of the observation (see the module docstring).

    Same interface and arguments as :class:`~agents.scripted.ScriptedExpert`; ``phase`` names the
    branch taken at the last step.
    """

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The action (5,) float32 for one observation (robot, objects, decoded-command one-hot)."""
        command, view = self._see(obs)
        wp = self._make_plan(command)  # the scripted dispatch, onto this class's one-step skills
        return self._model.action(view, wp)

    __call__ = act

    # -- one decision per verb (the scripted expert's skills, as one step each) ------------------------
    def _hold(self, why: str) -> Waypoint:  # type: ignore[override]
        self.phase = f"hold ({why})"
        return self._here()

    def _goto(self, c: Command) -> Waypoint:  # type: ignore[override]
        self.phase = "goto"
        return Waypoint(self._goto_target(c), self._model.yaw, self._keep_grip())

    def _pick(self, name: str) -> Waypoint:  # type: ignore[override]
        cfg = self.config
        v = self._v
        if self._held(name):
            self.phase = "lift"
            return Waypoint(np.r_[v.tcp[:2], self._grasp_z(name) + cfg.pick_lift], self._model.yaw, CLOSED)
        return self._grasp(name, 0.0)

    def _grasp(self, name: str, turn: float = 0.0) -> Waypoint:  # type: ignore[override]
        """One step of approach / descend / close on ``name``, judged from the observation alone."""
        cfg = self.config
        v = self._v
        gz = self._grasp_z(name)
        obj = v.pos(name)
        if self._closing():
            if self._near_hand(name) and v.opening > 0.4 * OBJECT_SPECS[name].grasp_width:
                self.phase = "close"
                return Waypoint(self._model.pos.copy(), self._model.yaw, CLOSED)
            other = next((n for n in OBJECTS if n != name and self._near_hand(n)), None)
            self.phase = "let go" if other else "reopen"
            return Waypoint(self._model.pos.copy(), self._model.yaw, OPEN)
        lo, hi = -math.pi + 0.05 + turn, math.pi - 0.05
        yaw = self._grip_yaw(name, lo, hi)
        xy_err = float(np.linalg.norm(v.tcp[:2] - obj[:2]))
        lined_up = abs(v.yaw - yaw) < 2 * cfg.yaw_tol and abs(self._model.yaw - yaw) < cfg.target_yaw_tol
        # at the grasp height, or the target is there and the hand close above it (the fingers may rest on a
        # round object and never get lower)
        down = v.tcp[2] < gz + cfg.fine_tol or (v.target[2] < gz + 0.002 and v.tcp[2] < gz + 0.012)
        if xy_err < cfg.fine_tol and down and lined_up:
            self.phase = "close"
            return Waypoint(np.r_[obj[:2], gz], yaw, CLOSED)
        if xy_err < cfg.pos_tol and lined_up:
            self.phase = "descend"
            return Waypoint(np.r_[obj[:2], gz], yaw, OPEN)
        if v.tcp[2] < gz + cfg.pregrasp_height - 0.03 and xy_err > 2 * cfg.pos_tol:
            self.phase = "clear"
            return Waypoint(np.r_[v.tcp[:2], gz + cfg.pregrasp_height], self._model.yaw, OPEN)
        self.phase = "approach"
        return Waypoint(np.r_[obj[:2], gz + cfg.pregrasp_height], yaw, OPEN)

    def _move(self, name: str, container: str) -> Waypoint:  # type: ignore[override]
        cfg = self.config
        v = self._v
        spec = CONTAINER_SPECS[container]
        rim = TABLE_TOP + spec.height
        box = v.container_pos[container]
        if self._over(name, container) and not self._held(name):
            # in (or falling into) the container: let go, rise clear, stay
            self.phase = "done"
            up = np.r_[v.tcp[:2], max(v.tcp[2], rim + cfg.retreat_height)] if self._hand_clear(name) else v.tcp
            return Waypoint(up, self._model.yaw, OPEN)
        if not self._held(name):
            return self._grasp(name, 0.0)
        gz = self._grasp_z(name)
        transit = max(TABLE_TOP + s.height for s in CONTAINER_SPECS.values()) + cfg.transit_clearance + gz
        release = rim + cfg.release_clearance + gz
        if np.linalg.norm(v.tcp[:2] - box[:2]) < cfg.pos_tol:
            if v.tcp[2] > release + cfg.pos_tol:
                self.phase = "lower"
                return Waypoint(np.r_[box[:2], release], self._model.yaw, CLOSED)
            self.phase = "release"
            return Waypoint(self._model.pos.copy(), self._model.yaw, OPEN)
        if v.tcp[2] < transit - 0.02:
            self.phase = "lift"
            return Waypoint(np.r_[v.tcp[:2], transit], self._model.yaw, CLOSED)
        self.phase = "transfer"
        return Waypoint(np.r_[box[:2], max(transit, v.tcp[2])], self._model.yaw, CLOSED)

    def _rotate(self, name: str) -> Waypoint:  # type: ignore[override]
        cfg = self.config
        v = self._v
        gz = self._grasp_z(name)
        turned = self.turned[name]  # counter-clockwise positive; the command wants clockwise
        if turned <= -cfg.rotate_goal:
            if self._closing() and self._near_hand(name):
                if self._lift(name) > 0.004:
                    self.phase = "set down"
                    return Waypoint(np.r_[v.tcp[:2], gz], self._model.yaw, CLOSED)
                self.phase = "release"
                return Waypoint(self._model.pos.copy(), self._model.yaw, OPEN)
            self.phase = "done"
            up = np.r_[v.tcp[:2], max(v.tcp[2], gz + cfg.pregrasp_height * 0.7)] if self._hand_clear(name) else v.tcp
            return Waypoint(up, self._model.yaw, OPEN)
        if self._held(name):
            if self._model.yaw <= -math.pi + 0.06:  # no wrist left to turn: set it down and grip again
                self.phase = "regrip"
                if self._lift(name) > 0.004:
                    return Waypoint(np.r_[v.tcp[:2], gz], self._model.yaw, CLOSED)
                return Waypoint(self._model.pos.copy(), self._model.yaw, OPEN)
            # raise and turn relative to the controller's target: a grasp above the grasp height must still
            # lift the object, and holding the target (not the sagging TCP) keeps the hand from drifting down
            here = self._model.pos
            if self._lift(name) < cfg.rotate_lift - 0.004:
                self.phase = "raise"
                return Waypoint(np.r_[here[:2], here[2] + 0.25 * self.limits.step_pos], self._model.yaw, CLOSED)
            self.phase = "turn"
            return Waypoint(here.copy(), self._model.yaw - self.limits.step_yaw, CLOSED)
        need = min(max(cfg.rotate_turn + turned, math.radians(25.0)), math.radians(110.0))
        return self._grasp(name, need)

    # -- what the observation shows -----------------------------------------------------
    def _closing(self) -> bool:
        """The gripper is commanded shut (the controller's opening target, in the observation)."""
        return self._v.gripper_target < 0.5 * MAX_OPENING

    def _hand_clear(self, name: str) -> bool:
        """The fingers have opened past the object, so rising will not drag it along."""
        return self._v.opening > min(OBJECT_SPECS[name].grasp_width + 0.02, MAX_OPENING - 0.005)

    def _over(self, name: str, container: str) -> bool:
        """Within the container's inner footprint, at any height (inside it, or falling into it)."""
        p = self._v.pos(name)
        c = self._v.container_pos[container]
        spec = CONTAINER_SPECS[container]
        return bool(abs(p[0] - c[0]) <= spec.inner[0] and abs(p[1] - c[1]) <= spec.inner[1]
                    and p[2] >= c[2] + spec.floor - 0.01)
