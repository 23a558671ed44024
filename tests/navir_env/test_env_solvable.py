"""Every verb can actually be done with the end-effector controller.

A scripted solver that reads the true state (test-only: no policy may) drives
``NavirCellEnv`` through ``EEController.set_target`` plus zero-motion actions,
and the env's own success check must fire.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS, POSES, Command
from navir_env import tasks
from navir_env.env import NavirCellEnv
from navir_env.scene import CONTAINER_SPECS, OBJECT_SPECS, TABLE_TOP


class Solver:
    def __init__(self, env: NavirCellEnv):
        self.env = env
        self.info: dict = {}
        self.done = False

    def hold(self, pos, yaw, grip, steps):
        for _ in range(steps):
            if self.done:
                return
            self.env.controller.set_target(pos, yaw)
            _, _, terminated, truncated, self.info = self.env.step(np.array([0, 0, 0, 0, grip], np.float32))
            self.done = terminated or truncated

    def object_yaw(self, name) -> float:
        return tasks.twist_about_z([1, 0, 0, 0], self.env.cell.object_quat(self.env.data, name))

    def grip_yaw(self, name) -> float:
        # fingers close along the object's body y axis; the gripper is symmetric under a half turn
        y = self.object_yaw(name)
        return (y + math.pi / 2) % math.pi - math.pi / 2

    def grasp(self, name):
        p = self.env.cell.object_pos(self.env.data, name)
        yaw = self.grip_yaw(name)
        z = TABLE_TOP + max(OBJECT_SPECS[name].half_height, 0.024)
        self.hold([p[0], p[1], z + 0.12], yaw, 1, 25)
        self.hold([p[0], p[1], z], yaw, 1, 20)
        self.hold([p[0], p[1], z], yaw, -1, 8)
        return p, yaw, z

    def drop_into(self, container, yaw, grip=-1):
        c = self.env.cell.container_pos(self.env.data, container)
        above = c + [0, 0, CONTAINER_SPECS[container].height + 0.09]
        self.hold(self.env.arm.tcp_pos(self.env.data) + [0, 0, 0.15], yaw, grip, 10)
        self.hold(above, yaw, grip, 30)
        self.hold(above, yaw, 1, 30)


def _env():
    return NavirCellEnv(clip_source=lambda s, r: (np.zeros(160, np.float32), np.zeros((2, 44, 88), np.uint8)))


@pytest.mark.parametrize("name", OBJECTS)
def test_pick(name):
    env = _env()
    env.reset(seed=1, options={"command": Command("pick", name)})
    s = Solver(env)
    p, yaw, z = s.grasp(name)
    s.hold([p[0], p[1], z + 0.2], yaw, -1, 30)
    assert s.info["is_success"], s.info["reason"]


@pytest.mark.parametrize("name,container", [(o, CONTAINERS[i % 2]) for i, o in enumerate(OBJECTS)])
def test_move(name, container):
    env = _env()
    env.reset(seed=2, options={"command": Command("move", name, container)})
    s = Solver(env)
    _, yaw, _ = s.grasp(name)
    s.drop_into(container, yaw)
    assert s.info["is_success"], s.info["reason"]


def test_place():
    env = _env()
    env.reset(seed=4, options={"command": Command("place", "mouse", "bin")})
    s = Solver(env)
    s.drop_into("bin", env.controller.target_yaw)
    assert s.info["is_success"], s.info["reason"]


@pytest.mark.parametrize("name", OBJECTS)
def test_rotate(name):
    env = _env()
    env.reset(seed=3, options={"command": Command("rotate", name)})
    s = Solver(env)
    p, yaw, z = s.grasp(name)
    s.hold([p[0], p[1], z + 0.01], yaw, -1, 5)
    s.hold([p[0], p[1], z + 0.01], yaw - math.radians(75), -1, 25)  # a clockwise wrist turn
    s.hold([p[0], p[1], z], yaw - math.radians(75), -1, 5)
    s.hold([p[0], p[1], z], yaw - math.radians(75), 1, 15)
    s.hold([p[0], p[1], z + 0.1], yaw - math.radians(75), 1, 15)
    assert s.info["is_success"], s.info["reason"]


@pytest.mark.parametrize("target", ("blue_cube", "bin", "ready"))
def test_goto(target):
    env = _env()
    command = Command("goto", target) if target in OBJECTS else Command("goto", location=target)
    env.reset(seed=5, options={"command": command})
    s = Solver(env)
    task = env.task
    assert isinstance(task, tasks.GotoTask)
    s.hold(task.target(env.data), 0.0, 1, 40)
    assert s.info["is_success"], s.info["reason"]
    assert target in POSES or target in CONTAINERS or s.info["disturbed"] == ()
