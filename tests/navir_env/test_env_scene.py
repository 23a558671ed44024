"""The xArm 6 MJCF and the composed cell: loading, kinematics, layouts, containers."""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
import pytest

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS
from navir_env import scene
from navir_env.scene import CONTAINER_SPECS, OBJECT_SPECS, TABLE_TOP


@pytest.fixture(scope="module")
def xarm_path() -> str:
    return str(scene.asset_path("xarm6", "xarm6.xml"))


@pytest.fixture(scope="module")
def cell():
    return scene.Cell(scene.build_model())


def test_xarm_loads_plain_and_with_mink(xarm_path):
    m = mujoco.MjModel.from_xml_path(xarm_path)
    cfg = mink.Configuration(m)
    assert cfg.q.shape == (m.nq,)
    assert {m.key(i).name for i in range(m.nkey)} >= {"home", "ready"}
    assert m.opt.timestep == pytest.approx(0.002)


def test_xarm_limits_and_efforts(xarm_path):
    m = mujoco.MjModel.from_xml_path(xarm_path)
    two_pi = 2 * math.pi
    limits = [(-two_pi, two_pi), (-2.059, 2.0944), (-3.927, 0.19198), (-two_pi, two_pi), (-1.69297, math.pi),
              (-two_pi, two_pi)]
    efforts = [50, 50, 32, 32, 32, 20]
    for i, ((lo, hi), eff) in enumerate(zip(limits, efforts), start=1):
        j = m.joint(f"joint{i}")
        assert m.jnt_type[j.id] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_allclose(m.jnt_range[j.id], [lo, hi], atol=1e-5)
        a = m.actuator(f"joint{i}")
        np.testing.assert_allclose(m.actuator_forcerange[a.id], [-eff, eff])
    # every moving link has mass and a positive-definite inertia
    for b in range(1, m.nbody):
        if m.body_jntnum[b]:
            assert m.body_mass[b] > 0 and np.all(m.body_inertia[b] > 0)


def test_xarm_kinematics_match_urdf(xarm_path):
    """At q = 0 the published flange position is (0.207, 0, 0.112), tool pointing down."""
    m = mujoco.MjModel.from_xml_path(xarm_path)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site("flange").xpos, [0.207, 0.0, 0.112], atol=1e-6)
    tcp = d.site("tcp")
    np.testing.assert_allclose(tcp.xpos, [0.207, 0.0, 0.112 - 0.172], atol=1e-6)
    np.testing.assert_allclose(tcp.xmat.reshape(3, 3)[:, 2], [0, 0, -1], atol=1e-6)
    # the wrist-to-flange offset changes with joint 5 exactly as the DH a5/d6 say
    d.qpos[4] = math.pi / 2
    mujoco.mj_kinematics(m, d)
    j5 = np.array([0.207 - 0.076, 0.0, 0.112 + 0.097])
    np.testing.assert_allclose(np.linalg.norm(d.site("flange").xpos - j5), math.hypot(0.076, 0.097), atol=1e-6)


def test_cell_has_named_bodies_cameras_and_loads_in_mink(cell):
    m = cell.model
    for name in OBJECTS:
        assert m.jnt_type[m.joint(name).id] == mujoco.mjtJoint.mjJNT_FREE
    for name in CONTAINERS:
        assert m.body_mocapid[m.body(name).id] >= 0
    for cam in scene.CAMERAS:
        m.camera(cam)
    mink.Configuration(m)
    assert 0.04 < OBJECT_SPECS["blue_cube"].grasp_width < 0.06


def test_layout_seeded_and_reproducible():
    a = scene.sample_layout(np.random.default_rng(7))
    b = scene.sample_layout(np.random.default_rng(7))
    c = scene.sample_layout(np.random.default_rng(8))
    assert a == b
    assert a != c


@pytest.mark.parametrize("seed", range(60))
def test_layout_non_overlapping_and_in_reach(seed):
    lay = scene.sample_layout(np.random.default_rng(seed))
    assert set(lay.objects) == set(OBJECTS) and set(lay.containers) == set(CONTAINERS)
    items = list(lay.objects.items())
    for i, (n1, (x1, y1, _)) in enumerate(items):
        assert math.hypot(x1, y1) <= scene.MAX_REACH
        for n2, (x2, y2, _) in items[i + 1:]:
            assert math.hypot(x1 - x2, y1 - y2) >= OBJECT_SPECS[n1].radius + OBJECT_SPECS[n2].radius
        for c, (cx, cy) in lay.containers.items():
            ox, oy = CONTAINER_SPECS[c].outer
            r = OBJECT_SPECS[n1].radius
            # distance from the object's centre to the container's outline exceeds its radius
            assert math.hypot(max(abs(x1 - cx) - ox, 0), max(abs(y1 - cy) - oy, 0)) > r
    (_, by), (_, ny) = lay.containers["box"], lay.containers["bin"]
    assert by * ny < 0  # opposite sides


def test_layout_rests_still(cell):
    """Objects placed by a layout sit on the table and do not move by themselves."""
    m = cell.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    cell.apply_layout(d, scene.sample_layout(np.random.default_rng(3)))
    before = cell.poses(d)
    for _ in range(250):
        mujoco.mj_step(m, d)
    after = cell.poses(d)
    np.testing.assert_allclose(after[:, :3], before[:, :3], atol=2e-3)
    for name in OBJECTS:
        z = cell.object_pos(d, name)[2]
        assert z == pytest.approx(TABLE_TOP + OBJECT_SPECS[name].half_height, abs=2e-3)


@pytest.mark.parametrize("container", CONTAINERS)
def test_container_catches_a_dropped_cube(cell, container):
    m = cell.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    cell.apply_layout(d, scene.sample_layout(np.random.default_rng(0)))
    cx, cy = 0.40, 0.35
    cell.set_container(d, container, cx, cy)
    other = [c for c in CONTAINERS if c != container][0]
    cell.set_container(d, other, 0.40, -0.45)
    cell.set_object_pose(d, "blue_cube", (cx + 0.02, cy - 0.01, 0.25), scene.yaw_quat(0.3))
    for _ in range(800):
        mujoco.mj_step(m, d)
    p = cell.object_pos(d, "blue_cube")
    spec = CONTAINER_SPECS[container]
    assert abs(p[0] - cx) < spec.inner[0] and abs(p[1] - cy) < spec.inner[1]
    assert p[2] == pytest.approx(spec.floor + 0.025, abs=3e-3)  # resting on the floor, not sunk or floating


def test_renders_every_camera(cell):
    m = cell.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("ready").id)
    cell.apply_layout(d, scene.sample_layout(np.random.default_rng(0)))
    from navir_env.rendering import make_renderer

    r, _ = make_renderer(m, 64, 64)
    with r:
        for cam in scene.CAMERAS:
            r.update_scene(d, camera=cam)
            img = r.render()
            assert img.shape == (64, 64, 3) and img.std() > 5


def test_cylinders_are_drawn_as_mesh_twins_that_change_no_physics(cell, monkeypatch):
    """Every cylinder primitive keeps its mass and contacts, hidden; a massless, non-colliding mesh draws it."""
    m = cell.model
    cylinders = [i for i in range(m.ngeom) if m.geom_type[i] == mujoco.mjtGeom.mjGEOM_CYLINDER]
    assert {m.geom(i).name for i in cylinders} >= {"base", "link1", "battery", "mouse_wheel"}
    for i in cylinders:
        twin = m.geom(f"{m.geom(i).name}_visual")
        assert m.geom_group[i] == scene.HIDDEN_GROUP and twin.group[0] < scene.HIDDEN_GROUP
        assert twin.type[0] == mujoco.mjtGeom.mjGEOM_MESH and twin.bodyid[0] == m.geom_bodyid[i]
        assert twin.contype[0] == 0 and twin.conaffinity[0] == 0
        np.testing.assert_array_equal(twin.rgba, m.geom_rgba[i])
    # the twins add nothing to any body: its mass and inertia are those of the cell drawn without them
    monkeypatch.setattr(scene, "_draw_cylinders_as_meshes", lambda spec: None)
    plain = mujoco.MjModel.from_xml_string(scene.build_spec().to_xml())  # compiled as build_model compiles
    assert plain.ngeom == m.ngeom - len(cylinders)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat"):
        np.testing.assert_array_equal(getattr(m, field), getattr(plain, field))


def test_renderers_size_their_buffer_to_the_image_and_leave_the_model_as_it_was(cell):
    from navir_env.rendering import Renderers

    m = cell.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    asked = (m.vis.global_.offwidth, m.vis.global_.offheight)
    renderers = Renderers(m)
    small = renderers.render(d, "front", 96, 64)
    big = renderers.render(d, "front", asked[0] + 40, 48)  # wider than the model's own buffer
    assert small.shape == (64, 96, 3) and big.shape == (48, asked[0] + 40, 3)
    assert (m.vis.global_.offwidth, m.vis.global_.offheight) == asked
    renderers.close()
