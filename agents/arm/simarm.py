"""``SimArm``: carry a :class:`~agents.arm.plan.MotionPlan` out in ``NavirCell-v0``, as the real arm would.

The plan is not the expert re-run: its steps, in the arm's frame and units, are
turned back into the cell's frame and played through the env's public action
interface, the way the xArm's controller plays them. Each move drives the
controller's TCP target (read from ``obs["robot"][TARGET_POS]``) along the straight
line to the move's target at the move's speed, the wrist turning in step with it
(a pure turn goes at the end-effector controller's yaw rate); then, as
``set_position(wait=True)`` does, it waits until the TCP is within
:data:`ARRIVE_MM` / :data:`ARRIVE_DEG` of the target. Each gripper step sets the
gripper and waits until the fingers stop. The episode (the planning episode's seed
and the calibration's layout, so the same start) ends with the plan, judged by the
env's own success check on the planned command.

``out`` records every episode to an MP4 (:class:`~agents.recording.RecordEpisode`);
``window`` shows it in MuJoCo's viewer (needs a display).
"""

from __future__ import annotations

import math
import os
from typing import Any

import gymnasium as gym
import numpy as np

from .calibration import Calibration
from .plan import Grip, MotionPlan, Move, cell_env
from .sdk import pose_target

__all__ = ["ARRIVE_MM", "ARRIVE_DEG", "SimArm", "EndOfPlan"]

ARRIVE_MM = 3.0
ARRIVE_DEG = 1.0
_ARRIVE_STEPS = 60  # control steps a move may take to settle before the replay goes on regardless
_GRIP_STEPS = 25
_SETTLE_STEPS = 10  # after the last step, for the outcome to come to rest
_MAX_EPISODE_STEPS = 100_000  # the replay ends the episode itself (EndOfPlan)


class EndOfPlan(gym.Wrapper):
    """Ends the episode when the plan is done: after :meth:`finish`, the next ``step`` returns
    ``terminated`` if the task succeeded, else ``truncated`` (so a recorder shows the outcome)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._finish = False

    def reset(self, **kwargs):
        self._finish = False
        return self.env.reset(**kwargs)

    def finish(self) -> None:
        self._finish = True

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._finish:
            ok = bool(info.get("is_success"))
            terminated, truncated = terminated or ok, truncated or not ok
            if not ok and not info.get("reason"):
                info = {**info, "reason": "the plan ended without success"}
        return obs, reward, terminated, truncated, info


class SimArm:
    """Carries plans out in the simulated cell (module docstring).

    Args:
        calibration: the cell the plans were made for.
        out: an MP4 path for the episodes (may hold ``{episode}``), or None.
        window: show the episodes in MuJoCo's viewer.
        camera, width, height: the video's camera and size.
    """

    def __init__(self, calibration: Calibration, *, out: str | os.PathLike | None = None, window: bool = False,
                 camera: str = "front", width: int = 480, height: int = 480):
        self.calibration = calibration
        self.ends = EndOfPlan(cell_env(max_episode_steps=_MAX_EPISODE_STEPS, render_mode="human" if window else None))
        self.env: gym.Env = self.ends
        if out is not None:
            from agents.recording import RecordEpisode

            self.env = RecordEpisode(self.ends, out, camera=camera, width=width, height=height, label="plan")
        self.out = out

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> SimArm:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def execute(self, plan: MotionPlan) -> dict[str, Any]:
        """Play ``plan`` in a fresh episode; what happened.

        Returns:
            ``success`` and ``reason`` (the env's verdict), ``steps`` (control steps), ``reached`` (the TCP
            pose, base frame, at the end of each move, by step index) and ``max_error_mm`` (the largest
            distance between a move's target and where the TCP settled); ``video`` with ``out``.
        """
        from agents.scripted import View
        from navir_env.api import MAX_OPENING, EELimits

        cal = self.calibration
        lim = EELimits()  # the cell_env's end-effector limits (its default)
        dt = float(self.env.unwrapped.dt)
        obs, info = self.env.reset(seed=int(plan.sim.get("seed", 0)),
                                   options={"command": plan.command, "layout": cal.layout()})
        state: dict[str, Any] = {"view": View.from_obs(obs), "info": info, "steps": 0, "done": False}
        grip = 1.0 if state["view"].opening > MAX_OPENING - 0.01 else -1.0

        def act(pos: np.ndarray, yaw: float) -> None:
            """One control step taking the controller's target towards (pos, yaw), the gripper at ``grip``."""
            if state["done"]:
                return
            v: View = state["view"]
            a = np.empty(5, np.float32)
            a[:3] = np.clip((pos - v.target) / lim.step_pos, -1.0, 1.0)
            a[3] = np.clip((yaw - v.target_yaw) / lim.step_yaw, -1.0, 1.0)
            a[4] = grip
            o, _, terminated, truncated, i = self.env.step(a)
            state.update(view=View.from_obs(o), info=i, steps=state["steps"] + 1, done=terminated or truncated)

        def hold() -> None:
            v: View = state["view"]
            act(v.target, v.target_yaw)

        reached: dict[int, list[float]] = {}
        worst = 0.0
        for k, s in enumerate(plan.steps):
            if isinstance(s, Grip):
                grip = 2.0 * cal.opening(s.pulse) / MAX_OPENING - 1.0
                last = state["view"].opening
                for n in range(_GRIP_STEPS):
                    hold()
                    now = state["view"].opening
                    if n >= 4 and abs(now - last) < 5e-4:
                        break
                    last = now
                continue
            assert isinstance(s, Move)
            pos_mm, yaw = pose_target(s.pose)
            goal = cal.table_in_base.base_to_cell(pos_mm)
            v0: View = state["view"]
            start, start_yaw = v0.target.astype(float), float(v0.target_yaw)
            turn = (yaw - start_yaw + math.pi) % (2 * math.pi) - math.pi
            n = max(1, math.ceil(float(np.linalg.norm(goal - start)) / (s.speed / 1000.0 * dt)),
                    math.ceil(abs(turn) / lim.step_yaw))
            for j in range(1, n + 1):
                act(start + (goal - start) * (j / n), start_yaw + turn * (j / n))
            for _ in range(_ARRIVE_STEPS):  # as set_position(wait=True): until the TCP is there
                v = state["view"]
                if (np.linalg.norm(v.tcp - goal) * 1000.0 < ARRIVE_MM
                        and abs(_wrap(v.yaw - yaw)) < math.radians(ARRIVE_DEG)):
                    break
                act(goal, start_yaw + turn)
            v = state["view"]
            reached[k] = [round(x, 2) for x in cal.to_base(v.tcp, v.yaw)]
            worst = max(worst, float(np.linalg.norm(v.tcp - goal)) * 1000.0)
        for _ in range(_SETTLE_STEPS - 1):
            hold()
        self.ends.finish()
        hold()
        info = state["info"]
        out = {"success": bool(info.get("is_success")), "reason": str(info.get("reason", "")),
               "steps": state["steps"], "seconds": round(state["steps"] * dt, 2), "reached": reached,
               "max_error_mm": round(worst, 2)}
        last = getattr(self.env, "last", None)
        if self.out is not None and last:
            out["video"] = last.get("path")
        return out


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
