"""Success predicates, initial states, disturbance bookkeeping and rewards of the five tasks.

Positive and negative cases are built by writing the state directly (free-joint
qpos, arm joints) and running ``mj_forward``; two end-to-end checks drive the
arm with the IK controller.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS, POSES, Command
from navir_env import robot, scene, tasks
from navir_env.scene import CONTAINER_SPECS, OBJECT_SPECS, TABLE_TOP, yaw_quat
from tests.navir_env.test_env_robot import SUBSTEPS, grasp_and_lift


@pytest.fixture(scope="module")
def model():
    return scene.build_model()


@pytest.fixture()
def env(model):
    cell = scene.Cell(model)
    arm = robot.Arm(model)
    data = mujoco.MjData(model)

    def start(command: Command, seed: int = 0) -> tasks.Task:
        task = tasks.make_task(command, cell, arm)
        rng = np.random.default_rng(seed)
        task.setup(data, rng, scene.sample_layout(rng))
        return task

    return model, data, cell, arm, start


def _forward(model, data):
    mujoco.mj_forward(model, data)


def _put_in(cell, data, name, container, dx=0.0, dy=0.0, dz=0.0):
    c = cell.container_pos(data, container)
    z = c[2] + CONTAINER_SPECS[container].floor + OBJECT_SPECS[name].half_height + dz
    cell.set_object_pose(data, name, (c[0] + dx, c[1] + dy, z), yaw_quat(0.3))


# -- commands -----------------------------------------------------------------
@pytest.mark.parametrize("command", [
    Command("pick"),
    Command("move", "blue_cube"),
    Command("move", "blue_cube", "home"),
    Command("place", None, "box"),
    Command("rotate", None),
    Command("goto"),
    Command("goto", "mouse", "box"),
])
def test_make_task_rejects_incomplete_commands(model, command):
    with pytest.raises(ValueError):
        tasks.make_task(command, scene.Cell(model), robot.Arm(model))


def test_task_class_rejects_other_verbs(model):
    with pytest.raises(ValueError):
        tasks.PickTask(Command("rotate", "mouse"), scene.Cell(model), robot.Arm(model))


# -- move / place -------------------------------------------------------------
@pytest.mark.parametrize("name", OBJECTS)
@pytest.mark.parametrize("container", CONTAINERS)
def test_move_success_when_object_rests_inside(env, name, container):
    model, data, cell, _, start = env
    task = start(Command("move", name, container))
    assert not task.evaluate(data).success  # the layout never starts inside a container
    _put_in(cell, data, name, container)
    _forward(model, data)
    assert task.evaluate(data) == tasks.Outcome(True)
    assert task.reward(data) == 1.0


def test_move_fails_next_to_or_above_the_container(env):
    model, data, cell, _, start = env
    task = start(Command("move", "blue_cube", "box"))
    inner = CONTAINER_SPECS["box"].inner[0]
    _put_in(cell, data, "blue_cube", "box", dx=inner + 0.05)  # just outside the wall
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "not inside the box" in out.reason
    _put_in(cell, data, "blue_cube", "box", dz=CONTAINER_SPECS["box"].height)  # floating above the rim
    _forward(model, data)
    assert not task.evaluate(data).success
    assert task.reward(data) == 0.0


def test_move_fails_in_the_wrong_container(env):
    model, data, cell, _, start = env
    task = start(Command("move", "green_cube", "bin"))
    _put_in(cell, data, "green_cube", "box")
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "in the box" in out.reason


def test_move_fails_while_object_still_moving(env):
    model, data, cell, _, start = env
    task = start(Command("move", "mouse", "box"))
    _put_in(cell, data, "mouse", "box")
    data.qvel[cell.object_qvel["mouse"]] = 0.3
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "moving" in out.reason


@pytest.mark.parametrize("name", OBJECTS)
def test_place_starts_with_object_held(env, name):
    model, data, cell, arm, start = env
    task = start(Command("place", name, "bin"), seed=3)
    assert task.held(data, name)
    assert np.linalg.norm(cell.object_pos(data, name) - arm.tcp_pos(data)) < 0.01
    out = task.evaluate(data)
    assert not out.success and "not inside" in out.reason
    assert task.disturbed(data) == ()
    # the grasp holds: a second of physics later it is still between the pads
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert task.held(data, name)


def test_place_reaches_its_hold_pose_where_the_ik_from_the_start_pose_stalls():
    """Seed 10020572 (a BC training episode): IK from the arm's start stalls 7 mm short of the hold pose;
    the reset used to raise and end a 10-minute training run. It now starts IK again from a named pose."""
    import gymnasium as gym

    import navir_env  # noqa: F401
    from tests.agents_helpers import SpyClips

    env = gym.make("NavirCell-v0", clip_source=SpyClips())
    try:
        env.reset(seed=10020572, options={"command": Command("place", "green_cube", "box")})
        task = env.unwrapped.task
        assert task.held(env.unwrapped.data, "green_cube")
    finally:
        env.close()


def test_place_fails_while_gripper_still_holds_object_inside(env):
    model, data, cell, arm, start = env
    task = start(Command("place", "blue_cube", "bin"), seed=1)
    ctl = robot.EEController(arm, 0.05)
    ctl.reset(data)
    c = cell.container_pos(data, "bin")
    q, err = robot.solve_pose(c + [0, 0, 0.04], ctl.target_yaw, q0=arm.q(data))
    assert err < 1e-3
    arm.set_state(data, q, arm.opening(data))
    _forward(model, data)
    cell.set_object_pose(data, "blue_cube", arm.tcp_pos(data), cell.object_quat(data, "blue_cube"))
    data.ctrl[arm.gripper_actuator] = 0.0
    for _ in range(50):
        mujoco.mj_step(model, data)
    assert task.inside(data, "blue_cube", "bin") and task.held(data, "blue_cube")
    out = task.evaluate(data)
    assert not out.success and "gripper" in out.reason


def test_place_end_to_end_drop_into_box(env):
    """Drive the held object over the box with IK, open, and the predicate turns true."""
    model, data, cell, arm, start = env
    task = start(Command("place", "yellow_cube", "box"), seed=5)
    ctl = robot.EEController(arm, 0.05)
    ctl.reset(data)
    c = cell.container_pos(data, "box")
    for grip, n in ((-1.0, 40), (1.0, 30)):
        for _ in range(n):
            ctl.set_target(c + [0, 0, 0.16], ctl.target_yaw)
            ctl.step(data, [0, 0, 0, 0, grip])
            for _ in range(SUBSTEPS):
                mujoco.mj_step(model, data)
            task.update(data)
    assert task.evaluate(data).success, task.evaluate(data).reason


# -- pick ---------------------------------------------------------------------
def test_pick_success_when_held_high(env):
    model, data, cell, arm, start = env
    place = start(Command("place", "white_ball", "box"))  # builds a held state 0.2 m up
    pick = tasks.make_task(Command("pick", "white_ball"), cell, arm)
    pick.record_initial(data)
    assert pick.lift(data, "white_ball") > tasks.LIFT_HEIGHT
    assert pick.evaluate(data).success
    # the same height without the gripper around it is not a pick
    p = cell.object_pos(data, "white_ball")
    cell.set_object_pose(data, "white_ball", p + [0.2, 0, 0])
    _forward(model, data)
    out = pick.evaluate(data)
    assert not out.success and "not held" in out.reason
    del place


def test_pick_fails_when_held_too_low(env):
    model, data, cell, arm, start = env
    pick = start(Command("pick", "blue_cube"))
    for i, name in enumerate(OBJECTS):  # clear the grasp site
        if name != "blue_cube":
            cell.place_on_table(data, name, 0.15 + 0.08 * i, -0.62)
    arm.set_pose(data, "ready")
    _forward(model, data)
    grasp_and_lift(model, data, cell, arm, "blue_cube", lift=0.05)
    assert pick.held(data, "blue_cube")
    out = pick.evaluate(data)
    assert not out.success and "only" in out.reason


def test_pick_on_another_object_is_not_success(env):
    model, data, cell, arm, start = env
    place = start(Command("place", "battery", "box"))
    pick = tasks.make_task(Command("pick", "mouse"), cell, arm)
    assert place.held(data, "battery") and not pick.evaluate(data).success


# -- goto ---------------------------------------------------------------------
def _arm_to(model, data, arm, pos):
    q, err = robot.solve_pose(pos, 0.0)
    assert err < 1e-3
    arm.set_state(data, q)
    _forward(model, data)


@pytest.mark.parametrize("target", OBJECTS + CONTAINERS)
def test_goto_object_or_container(env, target):
    model, data, _, arm, start = env
    command = Command("goto", target) if target in OBJECTS else Command("goto", location=target)
    task = start(command)
    goal = task.target(data)
    assert not task.evaluate(data).success
    _arm_to(model, data, arm, goal + [0.01, 0.0, 0.005])
    assert task.evaluate(data).success
    _arm_to(model, data, arm, goal + [0.0, 0.03, 0.0])
    out = task.evaluate(data)
    assert not out.success and "from the" in out.reason
    # the object target is above the object, the container target above the rim
    assert goal[2] >= TABLE_TOP + tasks.GOTO_CLEARANCE


@pytest.mark.parametrize("pose", POSES)
def test_goto_pose(env, pose):
    model, data, _, arm, start = env
    task = start(Command("goto", location=pose))
    assert not task.evaluate(data).success  # never starts at its own target
    arm.set_pose(data, pose)
    _forward(model, data)
    assert task.evaluate(data).success
    other = next(p for p in POSES if p != pose)
    arm.set_pose(data, other)
    _forward(model, data)
    assert not task.evaluate(data).success


def test_goto_dense_reward_improves_towards_target(env):
    model, data, _, arm, start = env
    task = start(Command("goto", "green_cube"))
    goal = task.target(data)
    rewards = []
    for off in (0.15, 0.05, 0.0):
        _arm_to(model, data, arm, goal + [off, 0, 0])
        rewards.append(task.reward(data, dense=True))
    assert rewards[0] < rewards[1] < rewards[2]
    assert rewards[2] == pytest.approx(1.0, abs=0.01)


# -- rotate -------------------------------------------------------------------
def _turn(cell, data, name, yaw_delta, roll=0.0, dz=0.0):
    p = cell.object_pos(data, name)
    q0 = cell.object_quat(data, name)
    turn = np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, [0, 0, 1], yaw_delta)
    if roll:
        r = np.zeros(4)
        mujoco.mju_axisAngle2Quat(r, [1, 0, 0], roll)
        mujoco.mju_mulQuat(turn, turn, r)
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, turn, q0)
    cell.set_object_pose(data, name, p + [0, 0, dz], q)


@pytest.mark.parametrize("name", OBJECTS)
def test_rotate_clockwise_succeeds_counterclockwise_fails(env, name):
    model, data, cell, _, start = env
    task = start(Command("rotate", name))
    assert not task.evaluate(data).success
    _turn(cell, data, name, math.radians(-70))
    _forward(model, data)
    assert task.evaluate(data).success, task.evaluate(data).reason
    task = start(Command("rotate", name))
    _turn(cell, data, name, math.radians(+70))
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "clockwise" in out.reason


def test_rotate_below_threshold_fails(env):
    model, data, cell, _, start = env
    task = start(Command("rotate", "blue_cube"))
    _turn(cell, data, "blue_cube", math.radians(-50))
    _forward(model, data)
    assert not task.evaluate(data).success


def test_rotate_accumulates_past_half_turn(env):
    model, data, cell, _, start = env
    task = start(Command("rotate", "battery"))
    for _ in range(4):  # 4 x -50 deg = -200 deg, which a single wrapped angle would read as +160
        _turn(cell, data, "battery", math.radians(-50))
        _forward(model, data)
        task.update(data)
    assert task.clockwise == pytest.approx(math.radians(200), abs=1e-6)
    assert task.evaluate(data).success


def test_rotate_must_leave_object_on_the_table(env):
    model, data, cell, _, start = env
    task = start(Command("rotate", "mouse"))
    _turn(cell, data, "mouse", math.radians(-80), dz=0.05)
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "resting" in out.reason
    task = start(Command("rotate", "battery"))
    _turn(cell, data, "battery", math.radians(-80), roll=math.radians(60))
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "tipped" in out.reason
    task = start(Command("rotate", "green_cube"))
    _put_in(cell, data, "green_cube", "bin")
    _turn(cell, data, "green_cube", math.radians(-80))
    _forward(model, data)
    out = task.evaluate(data)
    assert not out.success and "bin" in out.reason


def test_rotate_fails_while_the_gripper_still_holds_the_object(env, monkeypatch):
    model, data, cell, _, start = env
    task = start(Command("rotate", "blue_cube"))
    _turn(cell, data, "blue_cube", math.radians(-70))
    _forward(model, data)
    assert task.evaluate(data).success
    # Contact detection itself is tested by the move/place cases; here only the rule.
    monkeypatch.setattr(task, "touches_robot", lambda d, name: name == "blue_cube")
    out = task.evaluate(data)
    assert not out.success and "gripper" in out.reason


def test_rotate_counts_only_the_vertical_turn_of_a_rolling_ball(env):
    model, data, cell, _, start = env
    task = start(Command("rotate", "white_ball"))
    _turn(cell, data, "white_ball", 0.0, roll=math.radians(90))  # a pure roll is no turn
    _forward(model, data)
    task.update(data)
    assert abs(task.clockwise) < 1e-6 and not task.evaluate(data).success


def test_twist_about_z_sign():
    q0 = yaw_quat(0.4)
    assert tasks.twist_about_z(q0, yaw_quat(0.4 - 1.0)) == pytest.approx(-1.0)
    assert tasks.twist_about_z(q0, -yaw_quat(0.9)) == pytest.approx(0.5)  # double cover


# -- bookkeeping --------------------------------------------------------------
def test_disturbed_lists_other_moved_objects_only(env):
    model, data, cell, _, start = env
    task = start(Command("pick", "blue_cube"))
    assert task.disturbed(data) == ()
    cell.set_object_pose(data, "blue_cube", cell.object_pos(data, "blue_cube") + [0, 0, 0.1])
    p = cell.object_pos(data, "mouse")
    cell.set_object_pose(data, "mouse", p + [0.03, 0, 0], cell.object_quat(data, "mouse"))
    _turn(cell, data, "battery", math.radians(30))
    _forward(model, data)
    assert task.disturbed(data) == ("mouse", "battery")


def test_setup_is_seeded(env):
    model, data, cell, arm, start = env
    start(Command("place", "mouse", "box"), seed=11)
    a = data.qpos.copy()
    start(Command("place", "mouse", "box"), seed=11)
    np.testing.assert_array_equal(a, data.qpos)
    start(Command("place", "mouse", "box"), seed=12)
    assert not np.array_equal(a, data.qpos)


def _disturbed_reference(task, data) -> tuple[str, ...]:
    """Task.disturbed as first written: one object at a time, NumPy's norm and dot."""
    out = []
    for name in OBJECTS:
        if name == task.command.object:
            continue
        a = task.cell.object_qpos[name]
        now, start = data.qpos[a:a + 7], task._initial_poses[OBJECTS.index(name)]
        moved = np.linalg.norm(now[:3] - start[:3]) > tasks.DISTURB_DISTANCE
        angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(now[3:], start[3:])))))
        if moved or angle > tasks.DISTURB_ANGLE:
            out.append(name)
    return tuple(out)


def test_disturbed_agrees_with_its_per_object_formula_at_the_thresholds(env):
    """The fast path decides far from a threshold; within a hair of one the per-object formula does."""
    model, data, cell, _, start = env
    task = start(Command("pick", "blue_cube"))
    rng = np.random.default_rng(4)
    for k in range(400):
        task.record_initial(data)
        for name in OBJECTS[1:]:
            p, q = cell.object_pos(data, name), cell.object_quat(data, name)
            direction = rng.normal(size=3)
            # distances and turns at the thresholds, a few ulps either side, and far from them
            d = tasks.DISTURB_DISTANCE * (1.0 + rng.choice([0.0, 1e-16, -1e-16, 3e-16, 1e-3, -0.5]))
            data.qpos[cell.object_qpos[name]:cell.object_qpos[name] + 3] = p + d * direction / np.linalg.norm(direction)
            turn = tasks.DISTURB_ANGLE * (1.0 + rng.choice([0.0, 1e-15, -1e-15, 0.2, -0.2]))
            a = cell.object_qpos[name] + 3
            data.qpos[a:a + 4] = _rotated_about_z(q, turn)
        assert task.disturbed(data) == _disturbed_reference(task, data), k


def _rotated_about_z(q, angle):
    w1, z1 = math.cos(angle / 2), math.sin(angle / 2)
    w2, x2, y2, z2 = q
    return np.array([w1 * w2 - z1 * z2, w1 * x2 - z1 * y2, w1 * y2 + z1 * x2, w1 * z2 + z1 * w2])


def test_twists_about_z_is_the_written_out_product_bit_for_bit():
    def reference(q_from, q_to):
        a, b = np.asarray(q_from, float), np.asarray(q_to, float)
        w1, x1, y1, z1 = b.T
        w2, x2, y2, z2 = a[:, 0], -a[:, 1], -a[:, 2], -a[:, 3]
        w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
        return np.mod(2.0 * np.arctan2(z, w) + math.pi, 2.0 * math.pi) - math.pi

    rng = np.random.default_rng(5)
    for i in range(500):
        a = rng.normal(size=(8, 4))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b = a + rng.normal(size=(8, 4)) * 10.0 ** rng.uniform(-12, 0)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        if i % 3 == 0:
            b = a.copy()  # no turn: what every resting object reports each step
        assert tasks.twists_about_z(a, b).tobytes() == reference(a, b).tobytes()
