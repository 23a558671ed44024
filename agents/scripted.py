"""``ScriptedExpert``: one waypoint policy per verb, acting on the *decoded* command.

The expert reads only what a policy may read: the robot and object parts of
the observation and the decoded command one-hot in ``obs["command"]`` (as
:class:`~navir_env.wrappers.DecodeCommand` or the reference
:class:`~agents.oracle.OracleCommand` put it there). It never sees ``info``,
the env's task or the spoken command, so a wrong decode makes it do the wrong
thing, as in the real pipeline. An all-zero command (nothing decoded) holds
the arm still.

Each verb is a plan written as a generator of waypoints (TCP position, yaw,
gripper). Every step the plan re-reads the observation, so waypoints follow
objects that move, and each plan checks its own outcome from what it sees and
tries again if the attempt failed (a missed grasp, a dropped object, a short
turn):

========  ==================================================================
pick      approach above, descend, close, lift ~18 cm, hold
move      grasp (as pick), lift to transit height, carry above the
          container, lower to just above the rim, release, retreat, hold
place     as move; skips the grasp when the object is already in the hand
goto      track the target (object + clearance, container rim + clearance,
          or the named pose's TCP) and hold there
rotate    grasp, lift 1 cm, turn the wrist clockwise, lower, release, rise
========  ==================================================================

Waypoints become actions through the env's end-effector controller
(:class:`~navir_env.robot.EEController`): the expert reads the controller's TCP
target from the observation (``TARGET_POS``, ``TARGET_YAW``) and emits the
action that moves that target onto the waypoint (action x step, as
:func:`~navir_env.robot.integrate_target` integrates it), instead of chasing
the lagging arm and overshooting. How far each object has turned is read from
the observation too (``TURN``), so apart from where its plan has got to, the
expert acts on nothing the observation does not show. The observation layout
it reads is :mod:`navir_env.obs`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Mapping
from dataclasses import dataclass

import numpy as np

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS, POSES, Command
from navir_env.api import (
    CONTAINER_SPECS,
    GRIPPER,
    GRIPPER_TARGET,
    MAX_OPENING,
    OBJECT_SPECS,
    POSE_POS,
    POSE_QUAT,
    TABLE_TOP,
    TARGET_POS,
    TARGET_YAW,
    TCP_POS,
    TCP_QUAT,
    TURN,
    EELimits,
    integrate_target,
    object_row,
    pose_tcp,
)
from navir_env.tasks import GOTO_CLEARANCE, LIFT_HEIGHT, ROTATE_ANGLE, twist_about_z
from navir_env.wrappers import COMMAND_SIZE, command_from_one_hot

__all__ = ["ScriptedExpert", "ExpertConfig", "View", "Waypoint", "OPEN", "CLOSED"]

#: The gripper action of an open and a closed hand.
OPEN, CLOSED = 1.0, -1.0

# Turn symmetry of each object's grasp: fingers close along the body y axis;
# cubes fit either pair of faces, the ball any heading.
_GRIP_PERIOD: dict[str, float | None] = {
    "blue_cube": math.pi / 2, "yellow_cube": math.pi / 2, "green_cube": math.pi / 2,
    "white_ball": None, "mouse": math.pi, "battery": math.pi,
}


@dataclass(frozen=True)
class ExpertConfig:
    """Tunable geometry and timing of the scripted plans (metres, radians, control steps).

    Attributes:
        min_grasp_z: lowest TCP height for a grasp (the workspace floor is 2.1 cm).
        pregrasp_height: approach height above the grasp height.
        pick_lift: TCP rise above the grasp height for ``pick``
            (the task wants the object's bottom :data:`LIFT_HEIGHT` up).
        transit_clearance: held object's bottom above the higher container rim while carrying.
        release_clearance: held object's bottom above the rim when the gripper opens.
        retreat_height: TCP above the rim after a release.
        rotate_turn: clockwise wrist turn aimed for (the task needs :data:`ROTATE_ANGLE`).
        rotate_goal: observed turn the expert accepts as done.
        rotate_lift: object lift while turning, so it does not scrape the table.
        attempts: tries per plan before the expert gives up and holds.
        pos_tol, fine_tol, yaw_tol: "reached" tolerances for transit, grasp and wrist.
        target_yaw_tol: how close the controller's yaw target must be to the waypoint's yaw for
            "reached" (rad); not zero, so a policy it labels that stops a hair short still moves on.
    """

    min_grasp_z: float = 0.024
    pregrasp_height: float = 0.12
    pick_lift: float = 0.18
    transit_clearance: float = 0.06
    release_clearance: float = 0.02
    retreat_height: float = 0.12
    rotate_turn: float = math.radians(80.0)
    rotate_goal: float = ROTATE_ANGLE + math.radians(4.0)
    rotate_lift: float = 0.01
    attempts: int = 4
    pos_tol: float = 0.012
    fine_tol: float = 0.005
    yaw_tol: float = 0.05
    target_yaw_tol: float = 0.02


@dataclass(frozen=True)
class Waypoint:
    """Where the plan wants the TCP now: position (3,), yaw (rad), gripper (-1 closed .. 1 open)."""

    pos: np.ndarray
    yaw: float
    grip: float


@dataclass(frozen=True)
class View:
    """The parts of an observation the expert uses, unpacked (layout: :mod:`navir_env.obs`).

    ``target`` / ``target_yaw``: the controller's TCP target; ``turn``: each object's accumulated
    turn about +z since the episode began (rad, counter-clockwise positive).
    """

    tcp: np.ndarray
    yaw: float
    opening: float
    object_pose: Mapping[str, np.ndarray]
    container_pos: Mapping[str, np.ndarray]
    target: np.ndarray
    target_yaw: float
    gripper_target: float
    turn: Mapping[str, float]

    @classmethod
    def from_obs(cls, obs: Mapping[str, np.ndarray]) -> View:
        robot = np.asarray(obs["robot"], float)
        poses = np.asarray(obs["objects"], float)
        w, x, y, z = robot[TCP_QUAT]
        # heading of the TCP x axis, as EEController.tcp_yaw measures it
        yaw = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
        return cls(
            tcp=robot[TCP_POS].copy(),
            yaw=yaw,
            opening=float(robot[GRIPPER]),
            object_pose={n: poses[object_row(n)] for n in OBJECTS},
            container_pos={n: poses[object_row(n), POSE_POS] for n in CONTAINERS},
            target=robot[TARGET_POS].copy(),
            target_yaw=float(robot[TARGET_YAW]),
            gripper_target=float(robot[GRIPPER_TARGET]),
            turn={n: float(poses[object_row(n), TURN]) for n in OBJECTS},
        )

    def pos(self, name: str) -> np.ndarray:
        return self.object_pose[name][POSE_POS].copy()

    def yaw_of(self, name: str) -> float:
        return twist_about_z([1.0, 0.0, 0.0, 0.0], self.object_pose[name][POSE_QUAT])

    def upright(self, name: str) -> bool:
        w, x, y, _ = self.object_pose[name][POSE_QUAT]
        return name == "white_ball" or 1.0 - 2.0 * (x * x + y * y) > math.cos(math.radians(15.0))


class _TargetModel:
    """The env controller's TCP target: read from each observation, then moved by the action the expert emits
    (with the controller's own :func:`~navir_env.robot.integrate_target`)."""

    def __init__(self, limits: EELimits):
        self.limits = limits
        self.lower = np.array(limits.lower)
        self.upper = np.array(limits.upper)
        self.pos = np.zeros(3)
        self.yaw = 0.0

    def sync(self, view: View) -> None:
        self.pos = view.target.astype(float)
        self.yaw = view.target_yaw

    def action(self, view: View, wp: Waypoint) -> np.ndarray:
        lim = self.limits
        goal = np.clip(wp.pos, self.lower, self.upper)
        yaw_goal = float(np.clip(wp.yaw, -math.pi, math.pi))
        a = np.empty(5, np.float32)
        a[:3] = np.clip((goal - self.pos) / lim.step_pos, -1.0, 1.0)
        a[3] = np.clip((yaw_goal - self.yaw) / lim.step_yaw, -1.0, 1.0)
        a[4] = np.clip(wp.grip, -1.0, 1.0)
        self.pos, self.yaw = integrate_target(self.pos, self.yaw, a, view.tcp, lim)
        return a


Plan = Generator[Waypoint, None, object]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class ScriptedExpert:
    """Waypoint expert for every verb; acts only on the observation and the decoded command.

    Usage::

        expert = ScriptedExpert()
        obs, info = env.reset(seed=0)      # env wrapped in DecodeCommand or OracleCommand
        expert.reset()
        while True:
            obs, reward, terminated, truncated, info = env.step(expert.act(obs))
            ...

    Args:
        config: plan geometry and timing.
        limits: the env's end-effector limits (must match the env's ``ee_limits``).
    """

    def __init__(self, config: ExpertConfig = ExpertConfig(), limits: EELimits = EELimits()):
        self.config = config
        self.limits = limits
        self._model = _TargetModel(limits)
        self.reset()

    # -- public API -----------------------------------------------------------
    def reset(self) -> None:
        """Forget the last episode; call after every ``env.reset``."""
        self._fresh = True
        self._plan: Plan | None = None
        self._command: Command | None = None
        self._last: Waypoint | None = None
        self.turned: dict[str, float] = {}  # accumulated turn about +z since the episode began (obs TURN)
        self.view: View | None = None
        self.phase = "idle"

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The action (5,) float32 for one observation (robot, objects, decoded-command one-hot)."""
        command, view = self._see(obs)
        if self._fresh:
            self._fresh = False
            self._plan = self._make_plan(command)
            self._command = command
        elif command != self._command:
            # The decoded command is fixed per episode; a change means a new instruction.
            self._command = command
            self._plan = self._make_plan(command)
        assert self._plan is not None
        try:
            wp = next(self._plan)
        except StopIteration:
            wp = self._last if self._last is not None else self._here()
        self._last = wp
        return self._model.action(view, wp)

    __call__ = act

    def _see(self, obs: Mapping[str, np.ndarray]) -> tuple[Command | None, View]:
        """Read one observation: the decoded command, and the view, turns and controller target it shows."""
        command = self._decode(obs)
        view = View.from_obs(obs)
        self.view = view
        self.turned = dict(view.turn)
        self._model.sync(view)
        return command, view

    # -- decoding ---------------------------------------------------------------
    @staticmethod
    def _decode(obs: Mapping[str, np.ndarray]) -> Command | None:
        vec = obs.get("command")
        if isinstance(vec, Mapping) or vec is None or np.asarray(vec).shape != (COMMAND_SIZE,):
            raise ValueError("ScriptedExpert needs the decoded command one-hot in obs['command']; wrap the env in "
                             "navir_env.wrappers.DecodeCommand (or agents.oracle.OracleCommand for the reference)")
        try:
            return command_from_one_hot(np.asarray(vec))
        except ValueError:  # a malformed vector decodes to no command
            return None

    # -- plans ------------------------------------------------------------------
    def _make_plan(self, command: Command | None) -> Plan:
        """The skill for ``command`` (:class:`~agents.reactive.ReactiveExpert` reuses this dispatch)."""
        c = command
        if c is None:
            return self._hold("no command")
        if c.verb == "goto":
            if c.object is not None or c.location in CONTAINERS + POSES:
                return self._goto(c)
        elif c.verb == "pick" and c.object is not None:
            return self._pick(c.object)
        elif c.verb in ("move", "place") and c.object is not None and c.location in CONTAINERS:
            return self._move(c.object, c.location)
        elif c.verb == "rotate" and c.object is not None:
            return self._rotate(c.object)
        return self._hold(f"cannot act on {c}")

    def _hold(self, why: str) -> Plan:
        """Stay where the arm is, keeping the gripper as it is (a held object stays held)."""
        self.phase = f"hold ({why})"
        wp = self._here()
        while True:
            yield wp

    def _goto(self, c: Command) -> Plan:
        self.phase = "goto"
        grip = self._keep_grip()
        yaw = self._model.yaw
        while True:
            yield Waypoint(self._goto_target(c), yaw, grip)

    def _goto_target(self, c: Command) -> np.ndarray:
        """Where a goto command takes the TCP: above the object, above the container's rim, or the named pose."""
        v = self._v
        if c.object is not None:
            return v.pos(c.object) + [0.0, 0.0, GOTO_CLEARANCE]
        if c.location in CONTAINERS:
            return v.container_pos[c.location] + [0.0, 0.0, CONTAINER_SPECS[c.location].height + GOTO_CLEARANCE]
        return pose_tcp(c.location)

    def _pick(self, name: str) -> Plan:
        cfg = self.config
        for _ in range(cfg.attempts):
            if not self._held(name):
                ok = yield from self._grasp(name)
                if not ok:
                    continue
            self.phase = "lift"
            xy = self._v.tcp[:2].copy()
            z = self._grasp_z(name) + cfg.pick_lift
            yield from self._go(lambda v: np.r_[xy, z], self._model.yaw, CLOSED, cfg.pos_tol, 40)
            self.phase = "hold lifted"
            while self._held(name) and self._lift(name) >= LIFT_HEIGHT:
                yield Waypoint(np.r_[xy, z], self._model.yaw, CLOSED)
        yield from self._hold(f"gave up picking {name}")

    def _move(self, name: str, container: str) -> Plan:
        cfg = self.config
        spec = CONTAINER_SPECS[container]
        rim = TABLE_TOP + spec.height
        for _ in range(cfg.attempts):
            if not self._held(name):
                ok = yield from self._grasp(name)
                if not ok:
                    continue
            gz = self._grasp_z(name)
            transit = max(TABLE_TOP + s.height for s in CONTAINER_SPECS.values()) + cfg.transit_clearance + gz
            transit = max(transit, self._v.tcp[2])
            self.phase = "lift"
            xy = self._v.tcp[:2].copy()
            yaw = self._model.yaw
            yield from self._go(lambda v: np.r_[xy, transit], yaw, CLOSED, 0.02, 30)
            self.phase = "transfer"
            above = lambda v: np.r_[v.container_pos[container][:2], transit]  # noqa: E731
            yield from self._go(above, yaw, CLOSED, cfg.pos_tol, 60)
            if not self._held(name):
                continue  # dropped on the way: pick it up again from wherever it fell
            self.phase = "lower"
            release = lambda v: np.r_[v.container_pos[container][:2], rim + cfg.release_clearance + gz]  # noqa: E731
            yield from self._go(release, yaw, CLOSED, cfg.pos_tol, 30)
            self.phase = "release"
            yield from self._set_grip(OPEN, name)
            self.phase = "retreat"
            up = self._v.tcp[:2].copy()
            yield from self._go(lambda v: np.r_[up, rim + cfg.retreat_height], yaw, OPEN, 0.02, 30)
            for _ in range(10):  # let it settle before judging
                if self._inside(name, container):
                    break
                yield Waypoint(np.r_[up, rim + cfg.retreat_height], yaw, OPEN)
            self.phase = "hold done"
            while self._inside(name, container):
                yield Waypoint(np.r_[up, rim + cfg.retreat_height], yaw, OPEN)
        yield from self._hold(f"gave up moving {name} into the {container}")

    def _rotate(self, name: str) -> Plan:
        cfg = self.config
        for _ in range(cfg.attempts):
            if self.turned[name] <= -cfg.rotate_goal and not self._held(name):
                break
            need = max(cfg.rotate_turn + self.turned[name], math.radians(25.0))
            need = min(need, math.radians(110.0))
            if not self._held(name):
                ok = yield from self._grasp(name, turn=need)
                if not ok:
                    continue
            gz = self._grasp_z(name)
            xy = self._v.tcp[:2].copy()
            self.phase = "raise"
            start_yaw = self._model.yaw
            if start_yaw - need < -math.pi + 0.05:
                start_yaw = -math.pi + 0.05 + need  # never needed from a grasp; only after a hand-over
            yield from self._go(lambda v: np.r_[xy, gz + cfg.rotate_lift], start_yaw, CLOSED, cfg.fine_tol, 30)
            self.phase = "turn"
            yield from self._go(lambda v: np.r_[xy, gz + cfg.rotate_lift], start_yaw - need, CLOSED,
                                cfg.fine_tol, 40, yaw_tol=cfg.yaw_tol)
            self.phase = "set down"
            end_yaw = self._model.yaw
            yield from self._go(lambda v: np.r_[xy, gz], end_yaw, CLOSED, cfg.fine_tol, 15)
            self.phase = "release"
            yield from self._set_grip(OPEN, name)
            self.phase = "retreat"
            yield from self._go(lambda v: np.r_[xy, gz + cfg.pregrasp_height * 0.7], end_yaw, OPEN, 0.02, 25)
        self.phase = "hold done"
        yield from self._hold("rotate finished")

    # -- skills -------------------------------------------------------------------
    def _grasp(self, name: str, turn: float = 0.0) -> Generator[Waypoint, None, bool]:
        """Approach, descend and close on ``name``; True if it ends up between the fingers.

        ``turn``: a clockwise wrist turn that must still be possible after the grasp
        (the controller's yaw target is clipped to [-pi, pi], it does not wrap).
        """
        cfg = self.config
        if self._holding_other(name):
            yield from self._put_down()
        gz = self._grasp_z(name)
        lo, hi = -math.pi + 0.05 + turn, math.pi - 0.05

        self.phase = "clear"
        if self._v.tcp[2] < gz + cfg.pregrasp_height - 0.03:
            # rise before any sideways move, so the hand does not sweep across the table
            here = self._v.tcp[:2].copy()
            yield from self._go(lambda v: np.r_[here, gz + cfg.pregrasp_height], self._model.yaw, OPEN, 0.02, 20)

        self.phase = "approach"
        yield from self._go(lambda v: np.r_[v.pos(name)[:2], gz + cfg.pregrasp_height],
                                 lambda v: self._grip_yaw(name, lo, hi), OPEN, cfg.pos_tol, 60,
                                 yaw_tol=2 * cfg.yaw_tol)
        yaw = self._grip_yaw(name, lo, hi)  # frozen for the descent, so a nudged object cannot make the wrist hunt
        self.phase = "descend"
        yield from self._go(lambda v: np.r_[v.pos(name)[:2], gz], yaw, OPEN, cfg.fine_tol, 40, settle=2)
        self.phase = "close"
        yield from self._set_grip(CLOSED, name)
        return self._held(name)

    def _put_down(self) -> Plan:
        """Set whatever the closed hand holds down on the table under it, and let go."""
        self.phase = "put down"
        other = next((n for n in OBJECTS if self._near_hand(n)), None)
        xy = self._v.tcp[:2].copy()
        yaw = self._model.yaw
        z = self._grasp_z(other) + 0.005 if other else self._v.tcp[2]
        yield from self._go(lambda v: np.r_[xy, z], yaw, CLOSED, 0.01, 40)
        yield from self._set_grip(OPEN, other)
        yield from self._go(lambda v: np.r_[xy, z + 0.08], yaw, OPEN, 0.02, 20)

    def _go(self, pos: Callable[[View], np.ndarray], yaw: float | Callable[[View], float], grip: float,
            tol: float, max_steps: int, yaw_tol: float = math.inf, settle: int = 1
            ) -> Generator[Waypoint, None, bool]:
        """Track a (re-planned every step) waypoint until the TCP is within ``tol`` for ``settle`` steps."""
        inside = 0
        for _ in range(max_steps):
            v = self._v
            target = np.asarray(pos(v), float)
            y = float(np.clip(yaw(v) if callable(yaw) else yaw, -math.pi, math.pi))
            goal = np.clip(target, self._model.lower, self._model.upper)
            close = (np.linalg.norm(v.tcp - goal) < tol and abs(_wrap(v.yaw - y)) < yaw_tol
                     and abs(self._model.yaw - y) < self.config.target_yaw_tol)
            inside = inside + 1 if close else 0
            if inside >= settle:
                return True
            yield Waypoint(target, y, grip)
        return False

    def _set_grip(self, grip: float, name: str | None) -> Generator[Waypoint, None, None]:
        """Open or close in place until the fingers stop moving (or, opening, clear the object)."""
        pos = self._model.pos.copy()
        yaw = self._model.yaw
        width = OBJECT_SPECS[name].grasp_width if name else 0.0
        last = self._v.opening
        for i in range(20):
            yield Waypoint(pos, yaw, grip)
            now = self._v.opening
            still = abs(now - last) < 5e-4
            last = now
            if i >= 4 and still:
                return
            if grip > 0 and i >= 2 and now > min(width + 0.02, MAX_OPENING - 0.005):
                return

    # -- judging what the expert sees ------------------------------------------------
    @property
    def _v(self) -> View:
        assert self.view is not None
        return self.view

    def _here(self) -> Waypoint:
        return Waypoint(self._model.pos.copy(), self._model.yaw, self._keep_grip())

    def _keep_grip(self) -> float:
        # a hand closed at reset (a place episode) holds something: keep it closed
        return CLOSED if self._v.opening < MAX_OPENING - 0.01 else OPEN

    def _grasp_z(self, name: str) -> float:
        return TABLE_TOP + max(OBJECT_SPECS[name].half_height, self.config.min_grasp_z)

    def _grip_yaw(self, name: str, lo: float, hi: float) -> float:
        """Gripper heading that closes across the object's grasp axis, nearest the current wrist heading."""
        ref = self._model.yaw
        period = _GRIP_PERIOD[name]
        if period is None:
            return float(np.clip(ref, lo, hi))
        base = self._v.yaw_of(name)
        k0 = round((ref - base) / period)
        cands = [base + k * period for k in range(k0 - 4, k0 + 5) if lo <= base + k * period <= hi]
        return min(cands, key=lambda c: abs(c - ref))

    def _near_hand(self, name: str) -> bool:
        d = self._v.pos(name) - self._v.tcp
        return bool(np.linalg.norm(d[:2]) < 0.03 and abs(d[2]) < 0.035)

    def _held(self, name: str) -> bool:
        """Between closed fingers: near the TCP, and the fingers stopped at about its width."""
        width = OBJECT_SPECS[name].grasp_width
        return self._near_hand(name) and 0.4 * width < self._v.opening < width + 0.012

    def _holding_other(self, name: str) -> bool:
        return self._v.opening < MAX_OPENING - 0.01 and any(
            self._near_hand(n) for n in OBJECTS if n != name)

    def _lift(self, name: str) -> float:
        return float(self._v.pos(name)[2] - TABLE_TOP - OBJECT_SPECS[name].half_height)

    def _inside(self, name: str, container: str) -> bool:
        p = self._v.pos(name)
        c = self._v.container_pos[container]
        spec = CONTAINER_SPECS[container]
        return bool(abs(p[0] - c[0]) <= spec.inner[0] and abs(p[1] - c[1]) <= spec.inner[1]
                    and c[2] + spec.floor <= p[2] <= c[2] + spec.height)
