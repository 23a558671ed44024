"""One differential-IK step of mink, with the parts that never change computed once.

:class:`DiffIK` solves the quadratic program that ``mink.solve_ik(configuration,
[frame_task, posture_task], dt, "daqp", damping=..., limits=[ConfigurationLimit,
VelocityLimit])`` builds, and returns the same velocity **bit for bit**
(``tests/navir_env/test_env_ik.py`` checks it against mink on random configurations): the frame
task's residual comes from mink itself (``FrameTask.compute_qp_residual``), and every
other number is formed by the same NumPy and MuJoCo operations, in the same order, on
arrays of the same layout, before the same ``daqp.solve`` call that qpsolvers makes.

What it does not redo per call is the work that depends on nothing but the model and
``dt``, which mink's general code rebuilds each time: the posture task's weighted
Jacobian (its cost times the identity), the stacked constraint matrix of the limits
(projections onto the limited joints), the velocity limit's bounds, daqp's lower
bounds and constraint senses, and the qpsolvers ``Problem`` / ``Solution`` objects.
``Configuration.check_limits``, which mink runs first and which only logs a warning
for a configuration outside the joint range, is left out.

Supported: one ``FrameTask`` and one ``PostureTask`` on a model without free joints,
any number of ``ConfigurationLimit`` and ``VelocityLimit``.
"""

from __future__ import annotations

from collections.abc import Sequence

import daqp
import mink
import mujoco
import numpy as np

from .errors import EnvValueError

__all__ = ["DiffIK"]

# qpsolvers' daqp interface: no lower bound on an inequality row (G x <= h only)
_NO_LOWER = -1e30


class DiffIK:
    """``mink.solve_ik`` for a frame task plus a posture task under configuration and velocity limits.

    Args:
        model: the model of the configuration the tasks act on.
        frame_task: the frame task (its target may change between calls).
        posture_task: the posture task (its target may change between calls; its cost may not).
        limits: ``mink.ConfigurationLimit`` and ``mink.VelocityLimit`` objects, in the order
            mink would get them.
        dt: the integration step the velocity limits are scaled by (s).
        damping: mink's global Levenberg-Marquardt damping.

    Raises:
        ValueError: a free or ball joint in the model, or a limit of another type.
    """

    def __init__(self, model: mujoco.MjModel, frame_task: mink.FrameTask, posture_task: mink.PostureTask,
                 limits: Sequence[mink.ConfigurationLimit | mink.VelocityLimit], dt: float, damping: float):
        if np.any(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE) or np.any(model.jnt_type == mujoco.mjtJoint.mjJNT_BALL):
            raise EnvValueError("DiffIK supports hinge and slide joints only (no free or ball joints)")
        nv = model.nv
        self.model = model
        self.frame_task = frame_task
        self.posture_task = posture_task
        self.dt = float(dt)
        self.damping = float(damping)
        # mink stacks the tasks' weighted Jacobians; the posture block is cost * I (no free joint to zero).
        self._stacked = np.empty((frame_task.k + nv, nv))
        self._stacked[frame_task.k:] = posture_task.cost[:, None] * np.eye(nv)
        self._errors = np.empty(frame_task.k + nv)
        self._posture_error = np.empty(nv)
        # The limits' rows in mink's order: G is the same for every q, and so are the velocity limits' bounds;
        # a configuration limit's bounds are written per call into their slots of h.
        blocks, bounds = [], []
        self._config_limits: list[tuple[mink.ConfigurationLimit, slice, slice]] = []
        for limit in limits:
            if not isinstance(limit, (mink.ConfigurationLimit, mink.VelocityLimit)):
                raise EnvValueError(f"DiffIK does not handle {type(limit).__name__}")
            if limit.projection_matrix is None:
                continue  # no limited joint: mink leaves the limit out too
            rows = len(limit.projection_matrix)
            start = sum(len(b) for b in blocks)
            blocks += [limit.projection_matrix, -limit.projection_matrix]
            if isinstance(limit, mink.ConfigurationLimit):
                self._config_limits.append((limit, slice(start, start + rows), slice(start + rows, start + 2 * rows)))
                bounds += [np.zeros(rows)] * 2
            else:
                bounds += [self.dt * limit.limit] * 2
        self._G = np.vstack(blocks)
        self._h = np.hstack(bounds)  # daqp reads it and leaves it as it was
        self._lower = np.full(len(self._G), _NO_LOWER)
        self._sense = np.zeros(len(self._G), dtype=np.intc)
        self._dq = np.empty(nv)

    def solve(self, configuration: mink.Configuration) -> np.ndarray:
        """The velocity (nv,) that ``mink.solve_ik`` returns for ``configuration`` (kinematics up to date).

        Raises:
            mink.NoSolutionFound: daqp found no solution (as ``mink.solve_ik`` raises).
        """
        m, nv = self.model, self.model.nv
        q = configuration.data.qpos
        k = self.frame_task.k
        W, e = self._stacked, self._errors
        W[:k], e[:k], mu_frame = self.frame_task.compute_qp_residual(configuration)
        posture = self.posture_task
        mujoco.mj_differentiatePos(m, self._posture_error, 1.0, posture.target_q, q)
        posture_error = np.multiply(posture.cost, -posture.gain * self._posture_error, out=e[k:])
        mu_posture = posture.lm_damping * float(posture_error @ posture_error)
        H = W.T @ W
        c = -(e @ W)
        H.flat[:: nv + 1] += self.damping + (0.0 + mu_frame + mu_posture)

        h, dq = self._h, self._dq
        for limit, upper_rows, lower_rows in self._config_limits:
            mujoco.mj_differentiatePos(m, dq, 1.0, q, limit.upper)
            np.multiply(limit.gain, dq[limit.indices], out=h[upper_rows])
            mujoco.mj_differentiatePos(m, dq, 1.0, limit.lower, q)
            np.multiply(limit.gain, dq[limit.indices], out=h[lower_rows])
        x, _, exitflag, _ = daqp.solve(H, c, self._G, h, self._lower, self._sense, primal_start=None)
        if exitflag <= 0:
            raise mink.NoSolutionFound("daqp")
        return x / self.dt
