"""navir_env.ik.DiffIK against mink.solve_ik, and the speed-ups around it that must not change a number."""

from __future__ import annotations

import math

import mink
import numpy as np
import pytest

from navir_env.ik import DiffIK
from navir_env.robot import (
    ARM_JOINTS,
    MAX_JOINT_SPEED,
    MAX_OPENING,
    EELimits,
    down_rotation,
    integrate_target,
    pose_q,
    robot_model,
)


def _problem(orientation_cost: float, lm_damping: float, velocity: bool, dt: float):
    model = robot_model()
    configuration = mink.Configuration(model)
    frame = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=orientation_cost, lm_damping=lm_damping)
    posture = mink.PostureTask(model, cost=1e-3)
    posture.set_target(np.concatenate([pose_q("ready"), [MAX_OPENING / 2] * 2]))
    limits = [mink.ConfigurationLimit(model)]
    if velocity:
        limits.append(mink.VelocityLimit(model, {n: MAX_JOINT_SPEED for n in ARM_JOINTS}))
    return model, configuration, frame, posture, limits, dt


@pytest.mark.parametrize("setting", [
    (0.5, 1e-3, True, 0.05),  # EEController
    (1.0, 0.0, False, 0.1),  # the pose solver behind solve_pose
])
def test_diffik_is_mink_solve_ik_bit_for_bit(setting):
    model, configuration, frame, posture, limits, dt = _problem(*setting)
    ik = DiffIK(model, frame, posture, limits, dt, damping=1e-3)
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(model.jnt_range[:6, 0], -3.0), np.minimum(model.jnt_range[:6, 1], 3.0)
    for i in range(300):
        q = np.concatenate([rng.uniform(lo, hi), [MAX_OPENING / 2] * 2])
        if i % 5 == 0:
            q[6:] = rng.uniform(0.0, MAX_OPENING / 2, 2)  # fingers anywhere in their range too
        configuration.update(q)
        if i % 7 == 0:
            posture.set_target(configuration.q)  # a target that changes between calls
        target = rng.uniform([0.1, -0.5, 0.0], [0.7, 0.5, 0.6])
        frame.set_target(mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(down_rotation(rng.uniform(-math.pi, math.pi))), target))
        try:
            expected = mink.solve_ik(configuration, [frame, posture], dt, "daqp", damping=1e-3, limits=limits)
        except mink.NoSolutionFound:
            with pytest.raises(mink.NoSolutionFound):
                ik.solve(configuration)
            continue
        got = ik.solve(configuration)
        assert got.tobytes() == expected.tobytes(), f"configuration {i}"


def test_diffik_refuses_what_it_does_not_model():
    model, configuration, frame, posture, limits, dt = _problem(0.5, 0.0, True, 0.05)
    with pytest.raises(ValueError, match="does not handle"):
        DiffIK(model, frame, posture, limits + [object()], dt, 1e-3)


def _integrate_target_reference(target_pos, target_yaw, action, tcp, limits):
    """integrate_target as NumPy clips, the form it was first written in."""
    a = np.clip(np.asarray(action, float), -1.0, 1.0)
    tcp = np.asarray(tcp, float)
    target = np.asarray(target_pos, float) + a[:3] * limits.step_pos
    target = np.clip(target, tcp - limits.lead, tcp + limits.lead)
    pos = np.clip(target, np.array(limits.lower), np.array(limits.upper))
    return pos, float(np.clip(target_yaw + a[3] * limits.step_yaw, -math.pi, math.pi))


def test_integrate_target_matches_its_numpy_form_bit_for_bit():
    rng = np.random.default_rng(1)
    limits = EELimits()
    for i in range(3000):
        target = rng.uniform([0.0, -0.7, -0.1], [0.8, 0.7, 0.7])
        tcp = target + rng.normal(0.0, 0.05, 3)
        action = rng.uniform(-1.5, 1.5, 5).astype(np.float32 if i % 2 else np.float64)
        yaw = float(rng.uniform(-3.3, 3.3))
        if i % 11 == 0:
            action[rng.integers(5)] = np.nan
        pos, y = integrate_target(target, yaw, action, tcp, limits)
        ref_pos, ref_y = _integrate_target_reference(target, yaw, action, tcp, limits)
        assert pos.dtype == ref_pos.dtype and pos.tobytes() == ref_pos.tobytes()
        assert np.float64(y).tobytes() == np.float64(ref_y).tobytes()
