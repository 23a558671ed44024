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
        block = {"joint_pos": layout.JOINT_POS, "joint_vel": layout.JOINT_VEL,
                 "gripper": slice(layout.GRIPPER, layout.GRIPPER + 1), "tcp_pos": layout.TCP_POS,
                 "tcp_quat": layout.TCP_QUAT}[name]
        assert block.stop - block.start == size
        covered.extend(range(block.start, block.stop))
    assert covered == list(range(layout.ROBOT_SIZE))
    assert layout.ROBOT_SIZE == 20 and layout.TCP_POS == slice(13, 16) and layout.GRIPPER == 12
    assert layout.JOINT_STATE == slice(0, 12)


def test_object_rows_follow_the_grammar():
    assert layout.OBJECT_NAMES == OBJECTS + CONTAINERS
    assert layout.OBJECTS_SHAPE == (len(OBJECTS) + len(CONTAINERS), 7)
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
    v = layout.robot_vector(env.arm, d)
    d.qvel[:] = saved
    assert v.dtype == np.float32 and v[layout.JOINT_VEL][0] == 0.0 and np.all(np.isfinite(v))
