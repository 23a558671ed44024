"""navir_env.obs: the observation layout, and that the env's observations follow it."""

from __future__ import annotations

import numpy as np
import pytest

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS
from navir_avsr.media.spec import LIP_SHAPE
from navir_env import obs as layout
from navir_env.env import NavirCellEnv


def _clip(sentence, rng):
    return np.full(1600, 0.01, np.float32), np.zeros((10,) + LIP_SHAPE, np.uint8)


@pytest.fixture(scope="module")
def env():
    e = NavirCellEnv(clip_source=_clip)
    yield e
    e.close()


def test_robot_blocks_tile_the_vector_in_order():
    covered = []
    for name, size in layout.ROBOT_FIELDS:
        one = lambda i: slice(i, i + 1)  # noqa: E731
        block = {"joint_pos": layout.JOINT_POS, "joint_vel": layout.JOINT_VEL,
                 "gripper": one(layout.GRIPPER), "tcp_pos": layout.TCP_POS, "tcp_quat": layout.TCP_QUAT,
                 "target_pos": layout.TARGET_POS, "target_yaw": one(layout.TARGET_YAW),
                 "gripper_target": one(layout.GRIPPER_TARGET)}[name]
        assert block.stop - block.start == size
        covered.extend(range(block.start, block.stop))
    assert covered == list(range(layout.ROBOT_SIZE))
    # the blocks of earlier releases keep their places; the controller's targets follow them
    assert layout.TCP_POS == slice(13, 16) and layout.GRIPPER == 12 and layout.TARGET_POS == slice(20, 23)
    assert layout.ROBOT_SIZE == 25 and layout.JOINT_STATE == slice(0, 12)


def test_object_rows_follow_the_grammar():
    assert layout.OBJECT_NAMES == OBJECTS + CONTAINERS
    assert layout.OBJECTS_SHAPE == (len(OBJECTS) + len(CONTAINERS), layout.POSE_SIZE + 1)
    assert layout.TURN == layout.POSE_SIZE == layout.POSE_QUAT.stop
    assert [layout.object_row(n) for n in layout.OBJECT_NAMES] == list(range(len(layout.OBJECT_NAMES)))
    with pytest.raises(KeyError, match="unknown object"):
        layout.object_row("teapot")


def test_env_observation_follows_the_layout(env):
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.5, -0.3, 0.2, 0.4, -1.0], np.float32))
    arm, d, robot = env.arm, env.data, obs["robot"]
    assert env.observation_space["robot"].shape == (layout.ROBOT_SIZE,) == robot.shape
    assert env.observation_space["objects"].shape == layout.OBJECTS_SHAPE == obs["objects"].shape
    assert np.array_equal(robot[layout.JOINT_POS], arm.q(d).astype(np.float32))
    assert np.array_equal(robot[layout.JOINT_VEL], arm.qd(d).astype(np.float32))
    assert robot[layout.GRIPPER] == np.float32(arm.opening(d))
    assert np.array_equal(robot[layout.TCP_POS], arm.tcp_pos(d).astype(np.float32))
    assert np.array_equal(robot[layout.TCP_QUAT], arm.tcp_quat(d).astype(np.float32))
    ctl = env.controller
    assert np.array_equal(robot[layout.TARGET_POS], ctl.target_pos.astype(np.float32))
    assert robot[layout.TARGET_YAW] == np.float32(ctl.target_yaw)
    assert robot[layout.GRIPPER_TARGET] == np.float32(ctl.opening_cmd) == np.float32(0.0)  # closed: action -1
    # the actions moved the target, and it leads the lagging arm
    assert not np.allclose(robot[layout.TARGET_POS], robot[layout.TCP_POS], atol=1e-3)
    for name in OBJECTS:
        body = d.body(name)
        row = obs["objects"][layout.object_row(name)]
        assert np.allclose(row[layout.POSE_POS], body.xpos, atol=1e-6)
        assert np.allclose(np.abs(row[layout.POSE_QUAT] @ body.xquat), 1.0, atol=1e-6)
    for name in CONTAINERS:
        row = obs["objects"][layout.object_row(name)]
        assert np.allclose(row[layout.POSE_POS], d.body(name).xpos, atol=1e-6)


def test_robot_vector_reads_non_finite_as_zero(env):
    env.reset(seed=0)
    d = env.data
    saved = d.qvel.copy()
    d.qvel[env.arm.qvel_adr[0]] = np.inf
    v = layout.robot_vector(env.arm, d, [0.3, np.nan, 0.2], np.inf)
    d.qvel[:] = saved
    assert v[layout.TARGET_POS][1] == 0.0 and v[layout.TARGET_YAW] == 0.0
    assert v.dtype == np.float32 and v[layout.JOINT_VEL][0] == 0.0 and np.all(np.isfinite(v))


def _turned_about_z(quat_wxyz: np.ndarray, angle: float) -> np.ndarray:
    half = angle / 2.0
    rz = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
    w1, x1, y1, z1 = rz
    w2, x2, y2, z2 = quat_wxyz
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def test_turn_column_accumulates_each_objects_turn_past_half_a_circle(env):
    """obs["objects"][:, TURN]: the turn about +z since reset, step by step (a pose alone wraps at 180 deg)."""
    import mujoco

    env.reset(seed=5)
    d, name = env.data, OBJECTS[1]
    adr = env.cell.object_qpos[name]
    q0 = d.qpos[adr + 3:adr + 7].copy()
    for k in range(1, 11):  # 10 steps of -20 deg: -200 deg in all
        d.qpos[adr + 3:adr + 7] = _turned_about_z(q0, np.radians(-20.0 * k))
        mujoco.mj_forward(env.model, d)
        env.task.update(d)
    turns = layout.objects_array(env.cell, d, env.task.turns)[:, layout.TURN]
    assert turns[layout.object_row(name)] == pytest.approx(np.radians(-200.0), abs=1e-5)
    others = [layout.object_row(n) for n in layout.OBJECT_NAMES if n != name]
    assert np.allclose(turns[others], 0.0, atol=1e-6)
    obs, _ = env.reset(seed=5)  # a new episode starts from zero
    assert np.all(obs["objects"][:, layout.TURN] == 0.0)


def test_joint_control_reports_the_measured_tcp_as_its_target():
    e = NavirCellEnv(clip_source=_clip, control="joint")
    try:
        obs, _ = e.reset(seed=1)
        a = e.action_space.sample()
        for _ in range(2):
            obs, *_ = e.step(a)
        robot = obs["robot"]
        assert np.array_equal(robot[layout.TARGET_POS], robot[layout.TCP_POS])
        assert robot[layout.GRIPPER_TARGET] == np.float32(np.clip(a[6], 0.0, e.action_space.high[6]))
    finally:
        e.close()
