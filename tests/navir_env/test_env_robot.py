"""xArm 6 handles, named poses, the mink end-effector controller and grasping."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from navir_avsr.lang.grammar import OBJECTS, POSES
from navir_env import robot, scene
from navir_env.scene import OBJECT_SPECS

CONTROL_DT = 0.05
SUBSTEPS = 25


@pytest.fixture(scope="module")
def model():
    return scene.build_model()


@pytest.fixture()
def sim(model):
    """A cell with the arm at ``ready`` and every object parked out of the way."""
    d = mujoco.MjData(model)
    cell = scene.Cell(model)
    arm = robot.Arm(model)
    arm.set_pose(d, "ready")
    for i, name in enumerate(OBJECTS):
        cell.place_on_table(d, name, 0.15 + 0.08 * i, -0.62)
    cell.set_container(d, "box", 0.45, 0.47)
    cell.set_container(d, "bin", 0.20, 0.47)
    mujoco.mj_forward(model, d)
    return model, d, cell, arm


def _run(model, d, ctl, action, steps):
    for _ in range(steps):
        ctl.step(d, action)
        for _ in range(SUBSTEPS):
            mujoco.mj_step(model, d)


def _go(model, d, ctl, pos, yaw, grip, steps):
    for _ in range(steps):
        ctl.set_target(pos, yaw)
        ctl.step(d, [0, 0, 0, 0, grip])
        for _ in range(SUBSTEPS):
            mujoco.mj_step(model, d)


def _tilt_deg(arm, d) -> float:
    return math.degrees(math.acos(np.clip(-arm.tcp_mat(d)[2, 2], -1, 1)))


def test_named_poses_are_distinct_and_point_down():
    tcps = {p: robot.pose_tcp(p) for p in POSES}
    for i, a in enumerate(POSES):
        for b in POSES[i + 1:]:
            assert np.linalg.norm(tcps[a] - tcps[b]) > 0.1
    with pytest.raises(KeyError):
        robot.pose_q("sideways")


@pytest.mark.parametrize("pose", POSES)
def test_position_control_holds_named_pose(sim, pose):
    model, d, _, arm = sim
    arm.set_pose(d, "home" if pose != "home" else "up")
    d.ctrl[arm.actuator_ids] = robot.pose_q(pose)
    for _ in range(1500):  # 3 s
        mujoco.mj_step(model, d)
    assert np.linalg.norm(arm.tcp_pos(d) - robot.pose_tcp(pose)) < 3e-3
    assert _tilt_deg(arm, d) < 1.0


@pytest.mark.parametrize("pose", POSES)
def test_ee_controller_reaches_named_pose(sim, pose):
    model, d, _, arm = sim
    start = {"home": "up", "up": "ready", "ready": "home"}[pose]
    arm.set_pose(d, start)
    mujoco.mj_forward(model, d)
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    _go(model, d, ctl, robot.pose_tcp(pose), 0.0, 1.0, 40)
    assert np.linalg.norm(arm.tcp_pos(d) - robot.pose_tcp(pose)) < 5e-3
    assert _tilt_deg(arm, d) < 2.0


@pytest.mark.parametrize("axis", range(3))
@pytest.mark.parametrize("sign", (1.0, -1.0))
def test_ik_tracks_commanded_delta(sim, axis, sign):
    model, d, _, arm = sim
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    p0 = arm.tcp_pos(d)
    action = np.zeros(5)
    action[axis] = sign
    action[4] = 1.0
    _run(model, d, ctl, action, 4)
    _run(model, d, ctl, [0, 0, 0, 0, 1], 6)  # settle
    expected = p0.copy()
    expected[axis] += sign * 4 * ctl.limits.step_pos
    np.testing.assert_allclose(arm.tcp_pos(d), expected, atol=4e-3)
    assert _tilt_deg(arm, d) < 2.0


def test_yaw_action_turns_the_gripper(sim):
    model, d, _, arm = sim
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    y0 = arm.tcp_yaw(d)
    _run(model, d, ctl, [0, 0, 0, -1, 1], 5)
    _run(model, d, ctl, [0, 0, 0, 0, 1], 5)
    assert arm.tcp_yaw(d) - y0 == pytest.approx(-5 * ctl.limits.step_yaw, abs=0.02)
    assert _tilt_deg(arm, d) < 2.0


def test_gripper_action_sets_opening(sim):
    model, d, _, arm = sim
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    _run(model, d, ctl, [0, 0, 0, 0, -1], 10)
    assert arm.opening(d) < 2e-3
    _run(model, d, ctl, [0, 0, 0, 0, 0], 10)
    assert arm.opening(d) == pytest.approx(robot.MAX_OPENING / 2, abs=2e-3)
    # both fingers move together (the coupling), so the TCP stays centred between the pads
    left, right = d.qpos[arm.finger_qpos_adr]
    assert left == pytest.approx(right, abs=1e-3)


def test_workspace_floor_keeps_pads_off_the_table(sim):
    model, d, _, arm = sim
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    _run(model, d, ctl, [0, 0, -1, 0, 1], 25)
    assert arm.tcp_pos(d)[2] >= ctl.limits.lower[2] - 3e-3
    q = arm.q(d)
    assert np.all(q >= arm.lower - 1e-3) and np.all(q <= arm.upper + 1e-3)


@pytest.mark.parametrize("x,y", [(0.26, -0.26), (0.26, 0.26), (0.56, 0.0), (0.50, -0.26), (0.50, 0.26)])
@pytest.mark.parametrize("yaw", (0.0, math.pi / 2))
def test_layout_region_is_reachable_pointing_down(x, y, yaw):
    for z in (0.022, 0.15):
        _, err = robot.solve_pose([x, y, z], yaw)
        assert err < 1e-3


def grasp_and_lift(model, d, cell, arm, name, yaw=0.0, lift=0.30):
    """Scripted grasp of ``name`` placed at (0.45, 0) with ``yaw``; returns the object's drift in the TCP frame."""
    cell.place_on_table(d, name, 0.45, 0.0, yaw)
    mujoco.mj_forward(model, d)
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    zg = max(OBJECT_SPECS[name].half_height, 0.024)
    gyaw = yaw if abs(yaw) <= math.pi / 2 else yaw - math.copysign(math.pi, yaw)
    _go(model, d, ctl, [0.45, 0, 0.15], gyaw, 1, 20)
    _go(model, d, ctl, [0.45, 0, zg], gyaw, 1, 20)
    _go(model, d, ctl, [0.45, 0, zg], gyaw, -1, 10)
    rel0 = arm.tcp_mat(d).T @ (cell.object_pos(d, name) - arm.tcp_pos(d))
    z0 = cell.object_pos(d, name)[2]
    _go(model, d, ctl, [0.45, 0, zg + lift], gyaw, -1, 30)
    _go(model, d, ctl, [0.30, 0.20, zg + lift], gyaw, -1, 20)  # and carry it sideways
    rel1 = arm.tcp_mat(d).T @ (cell.object_pos(d, name) - arm.tcp_pos(d))
    return cell.object_pos(d, name)[2] - z0, rel1 - rel0


@pytest.mark.parametrize("name", OBJECTS)
def test_grasped_object_survives_30cm_lift(sim, name):
    model, d, cell, arm = sim
    lifted, drift = grasp_and_lift(model, d, cell, arm, name, yaw=0.4)
    assert lifted == pytest.approx(0.30, abs=0.01)
    # soft contacts let the object creep a few mm along the pads during a fast lift; it must not slide out
    assert np.linalg.norm(drift) < 1e-2
    assert arm.opening(d) == pytest.approx(OBJECT_SPECS[name].grasp_width, abs=4e-3)


def test_empty_gripper_does_not_lift_object(sim):
    """Negative control for the grasp test: with the gripper left open the cube stays put."""
    model, d, cell, arm = sim
    cell.place_on_table(d, "blue_cube", 0.45, 0.0, 0.0)
    mujoco.mj_forward(model, d)
    ctl = robot.EEController(arm, CONTROL_DT)
    ctl.reset(d)
    _go(model, d, ctl, [0.45, 0, 0.025], 0.0, 1, 30)
    _go(model, d, ctl, [0.45, 0, 0.3], 0.0, 1, 20)
    assert cell.object_pos(d, "blue_cube")[2] == pytest.approx(0.025, abs=3e-3)


def test_integrate_target_is_the_controllers_target_update(sim):
    model, d, _, arm = sim
    limits = robot.EELimits()
    ctl = robot.EEController(arm, CONTROL_DT, limits)
    ctl.reset(d)
    rng = np.random.default_rng(0)
    for _ in range(12):
        action = rng.uniform(-1.3, 1.3, 5)  # beyond [-1, 1] too: both clip
        pos, yaw, tcp = ctl.target_pos.copy(), ctl.target_yaw, arm.tcp_pos(d)
        want = robot.integrate_target(pos, yaw, action, tcp, limits)
        _run(model, d, ctl, action, 1)
        assert np.array_equal(ctl.target_pos, want[0]) and ctl.target_yaw == want[1]  # bit for bit


def test_integrate_target_contract():
    lim = robot.EELimits()
    tcp = np.array([0.4, 0.0, 0.3])
    pos0 = tcp.copy()
    # one full step moves by step_pos / step_yaw
    pos, yaw = robot.integrate_target(pos0, 0.2, [1, -1, 0, 1, 0.5], tcp, lim)
    assert np.allclose(pos, tcp + [lim.step_pos, -lim.step_pos, 0]) and yaw == pytest.approx(0.2 + lim.step_yaw)
    assert np.array_equal(pos0, tcp)  # the input is not modified
    # the action is clipped to [-1, 1]
    assert np.array_equal(robot.integrate_target(pos0, 0.0, [5, 0, 0, 0], tcp, lim)[0],
                          robot.integrate_target(pos0, 0.0, [1, 0, 0, 0], tcp, lim)[0])
    # the target never leads the measured TCP by more than `lead` on an axis
    ahead = tcp + [lim.lead, 0, 0]
    pos, _ = robot.integrate_target(ahead, 0.0, [1, 0, 0, 0], tcp, lim)
    assert pos[0] == pytest.approx(tcp[0] + lim.lead)
    # ... and stays in the workspace box
    pos, _ = robot.integrate_target(np.array(lim.lower), 0.0, [-1, -1, -1, 0], np.array(lim.lower), lim)
    assert np.allclose(pos, lim.lower)
    # the yaw is clipped at +-pi, not wrapped
    assert robot.integrate_target(pos0, math.pi - 0.01, [0, 0, 0, 1], tcp, lim)[1] == pytest.approx(math.pi)
