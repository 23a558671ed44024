"""The NAVIR cell, composed in code with MuJoCo's ``MjSpec``.

The cell is the xArm 6 (``assets/xarm6/xarm6.xml``) bolted at the origin of a
table whose top is the plane z = 0, six graspable objects on free joints, and
two open containers (``box``, ``bin``). Object and container names are the
grammar's symbols (:data:`navir_avsr.lang.grammar.OBJECTS`, ``CONTAINERS``), so a
decoded :class:`~navir_avsr.lang.grammar.Command` names scene bodies directly.

Containers are mocap bodies: they are static for the physics but a reset can
move them through ``data.mocap_pos`` without recompiling the model, and their
pose lives in ``MjData`` so a saved state carries it.

Layouts (:func:`sample_layout`) are seeded, non-overlapping and inside the
region the arm reaches with the gripper pointing down.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import mujoco
import numpy as np

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS

from .errors import EnvStateError, EnvValueError

__all__ = [
    "TABLE_TOP",
    "ObjectSpec",
    "ContainerSpec",
    "OBJECT_SPECS",
    "CONTAINER_SPECS",
    "CAMERAS",
    "TABLE_CENTRE",
    "TABLE_HALF",
    "Layout",
    "check_layout",
    "asset_path",
    "build_spec",
    "build_model",
    "Cell",
    "sample_layout",
]

TABLE_TOP = 0.0  # the table surface is the world plane z = 0; the robot base stands on it
TABLE_CENTRE: tuple[float, float] = (0.35, 0.0)  # (x, y) of the table top's centre (m)
TABLE_HALF: tuple[float, float] = (0.6, 0.75)  # half-extents (x, y) of the table top (m)
GEOM = mujoco.mjtGeom
CAMERAS: tuple[str, ...] = ("front", "overhead", "wrist")

# Objects and the world are contype 1 / conaffinity 3, the robot 2 / 1 (see
# xarm6.xml): everything collides except robot links with each other.
_CONTYPE, _CONAFFINITY = 1, 3


def asset_path(*parts: str):
    """Path of a file under the assets folder (``navir_assets`` installed, ``assets`` in a checkout)."""
    try:
        import navir_assets as assets  # type: ignore[import-not-found]
    except ImportError:
        import assets  # type: ignore[no-redef]
    return assets.path(*parts)


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object.

    Attributes:
        rgba: colour.
        mass: kg.
        half_height: centre height above the table when resting upright (m).
        radius: radius of a circle on the table that contains the footprint (m),
            used for non-overlapping layouts.
        grasp_width: width across the fingers when grasped along the body y axis (m).
    """

    rgba: tuple[float, float, float, float]
    mass: float
    half_height: float
    radius: float
    grasp_width: float


@dataclass(frozen=True)
class ContainerSpec:
    """An open container: a floor and four walls.

    Attributes:
        inner: inner half-extents (x, y) in m.
        height: wall height above the table (m).
        wall: wall thickness (m).
        floor: floor thickness (m).
        rgba: colour.
    """

    inner: tuple[float, float]
    height: float
    wall: float
    floor: float
    rgba: tuple[float, float, float, float]

    @property
    def outer(self) -> tuple[float, float]:
        return (self.inner[0] + self.wall, self.inner[1] + self.wall)


# Realistic sizes and masses: 5 cm wooden cubes (~90 g), a 6 cm ball (~50 g),
# an 11 x 6.2 x 3.5 cm computer mouse (~90 g), a D cell (34 x 61 mm, ~140 g)
# lying on its side so the gripper closes across its diameter and a turn about
# the vertical is visible.
OBJECT_SPECS: dict[str, ObjectSpec] = {
    "blue_cube": ObjectSpec((0.10, 0.25, 0.85, 1), 0.09, 0.025, 0.036, 0.05),
    "yellow_cube": ObjectSpec((0.95, 0.80, 0.10, 1), 0.09, 0.025, 0.036, 0.05),
    "green_cube": ObjectSpec((0.15, 0.70, 0.25, 1), 0.09, 0.025, 0.036, 0.05),
    "white_ball": ObjectSpec((0.95, 0.95, 0.95, 1), 0.05, 0.030, 0.030, 0.06),
    "mouse": ObjectSpec((0.15, 0.15, 0.17, 1), 0.09, 0.0175, 0.063, 0.062),
    "battery": ObjectSpec((0.80, 0.55, 0.10, 1), 0.14, 0.0171, 0.035, 0.0342),
}
CONTAINER_SPECS: dict[str, ContainerSpec] = {
    "box": ContainerSpec((0.075, 0.075), 0.07, 0.006, 0.006, (0.62, 0.45, 0.28, 1)),
    "bin": ContainerSpec((0.09, 0.07), 0.09, 0.008, 0.008, (0.35, 0.38, 0.42, 1)),
}
assert tuple(OBJECT_SPECS) == OBJECTS and tuple(CONTAINER_SPECS) == CONTAINERS


def _look_at(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Quaternion of a MuJoCo camera at ``pos`` looking at ``target`` (cameras look along -z)."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    right = np.cross(f, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, f)
    mat = np.column_stack([right, cam_up, -f])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat


def _add_object(world: mujoco.MjsBody, name: str, spec: ObjectSpec) -> None:
    body = world.add_body(name=name, pos=[0.4, 0.0, spec.half_height])
    body.add_freejoint(name=name)
    common = dict(rgba=list(spec.rgba), contype=_CONTYPE, conaffinity=_CONAFFINITY, condim=4,
                  friction=[1.0, 0.01, 0.001], solref=[0.005, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0])
    if name.endswith("_cube"):
        body.add_geom(name=name, type=GEOM.mjGEOM_BOX, size=[0.025] * 3, mass=spec.mass, **common)
    elif name == "white_ball":
        # condim 6 adds rolling friction so a released ball settles instead of rolling away.
        common.update(condim=6, friction=[1.0, 0.005, 0.0005])
        body.add_geom(name=name, type=GEOM.mjGEOM_SPHERE, size=[0.03, 0, 0], mass=spec.mass, **common)
    elif name == "mouse":
        # a flat shell plus a domed top; the body origin is the geometric centre
        body.add_geom(name=name, type=GEOM.mjGEOM_BOX, size=[0.055, 0.031, 0.0075],
                      pos=[0, 0, -0.01], mass=0.6 * spec.mass, **common)
        body.add_geom(name="mouse_top", type=GEOM.mjGEOM_ELLIPSOID, size=[0.054, 0.030, 0.015],
                      pos=[0, 0, 0.0025], mass=0.4 * spec.mass, **common)
        body.add_geom(name="mouse_wheel", type=GEOM.mjGEOM_CYLINDER, size=[0.005, 0.002, 0],
                      pos=[0.03, 0, 0.0175], quat=[0.7071068, 0, 0.7071068, 0], mass=0.0,
                      rgba=[0.5, 0.5, 0.5, 1], contype=0, conaffinity=0, group=1)
    elif name == "battery":
        # D cell lying along its body x axis: cylinder plus the + terminal nub
        axis_quat = [0.7071068, 0, 0.7071068, 0]
        body.add_geom(name=name, type=GEOM.mjGEOM_CYLINDER, size=[0.0171, 0.0285, 0],
                      quat=axis_quat, mass=spec.mass, **common)
        body.add_geom(name="battery_minus", type=GEOM.mjGEOM_CYLINDER, size=[0.0172, 0.0025, 0],
                      pos=[-0.026, 0, 0], quat=axis_quat, mass=0.0, rgba=[0.1, 0.1, 0.1, 1],
                      contype=0, conaffinity=0, group=1)
        body.add_geom(name="battery_plus", type=GEOM.mjGEOM_CYLINDER, size=[0.005, 0.001, 0],
                      pos=[0.0295, 0, 0], quat=axis_quat, mass=0.0, rgba=[0.7, 0.7, 0.7, 1],
                      contype=0, conaffinity=0, group=1)
    else:  # pragma: no cover - guarded by the assert on OBJECT_SPECS
        raise EnvValueError(f"no geometry for object {name!r}")


def _add_container(world: mujoco.MjsBody, name: str, spec: ContainerSpec) -> None:
    body = world.add_body(name=name, mocap=True, pos=[0.4, 0.3, 0.0])
    ix, iy = spec.inner
    ox, oy = spec.outer
    h, t = spec.height, spec.wall
    common = dict(rgba=list(spec.rgba), contype=_CONTYPE, conaffinity=_CONAFFINITY, condim=3,
                  friction=[0.8, 0.01, 0.001])
    body.add_geom(name=f"{name}_floor", type=GEOM.mjGEOM_BOX, size=[ox, oy, spec.floor / 2],
                  pos=[0, 0, spec.floor / 2], **common)
    for side, (sx, sy, px, py) in {
        "px": (t / 2, oy, ix + t / 2, 0.0),
        "nx": (t / 2, oy, -ix - t / 2, 0.0),
        "py": (ix, t / 2, 0.0, iy + t / 2),
        "ny": (ix, t / 2, 0.0, -iy - t / 2),
    }.items():
        body.add_geom(name=f"{name}_wall_{side}", type=GEOM.mjGEOM_BOX, size=[sx, sy, h / 2],
                      pos=[px, py, h / 2], **common)


def build_spec(shadows: bool = False) -> mujoco.MjSpec:
    """The cell as an editable ``MjSpec`` (robot, table, objects, containers, cameras, lights).

    Args:
        shadows: let the key light cast shadows. Off by default: on a CPU
            (llvmpipe) shadow maps cut 480x480 rendering from ~40 to ~9 fps.
    """
    spec = mujoco.MjSpec.from_file(str(asset_path("xarm6", "xarm6.xml")))
    spec.modelname = "navir_cell"
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 1280
    spec.visual.quality.offsamples = 2
    spec.visual.quality.shadowsize = 2048
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    spec.stat.center = [0.35, 0.0, 0.15]
    spec.stat.extent = 1.0

    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=256, height=256,
                     rgb1=[0.62, 0.70, 0.78], rgb2=[0.12, 0.13, 0.15])
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                           rgb1=[0.32, 0.34, 0.36], rgb2=[0.28, 0.30, 0.32])
    spec.add_material(name="floor", texrepeat=[6, 6]).textures[
        mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    spec.add_material(name="table", rgba=[0.78, 0.72, 0.62, 1], specular=0.1, shininess=0.1)

    world = spec.worldbody
    # A plane's third size is its rendering grid (lit per vertex): 0.2 m draws 1/16 of the vertices of 0.05 m,
    # renders the front camera ~15 % faster on a software rasteriser, and changes no pixel by more than one
    # level (docs/env/profile.md); collisions with a plane ignore its size.
    world.add_geom(name="floor", type=GEOM.mjGEOM_PLANE, size=[3, 3, 0.2], pos=[0, 0, -0.75],
                   material="floor", contype=_CONTYPE, conaffinity=_CONAFFINITY)
    world.add_geom(name="table", type=GEOM.mjGEOM_BOX, size=[*TABLE_HALF, 0.02], pos=[*TABLE_CENTRE, TABLE_TOP - 0.02],
                   material="table", contype=_CONTYPE, conaffinity=_CONAFFINITY, condim=3,
                   friction=[0.7, 0.01, 0.001])
    for i, (x, y) in enumerate([(-0.2, -0.7), (-0.2, 0.7), (0.9, -0.7), (0.9, 0.7)]):
        world.add_geom(name=f"table_leg{i}", type=GEOM.mjGEOM_BOX, size=[0.03, 0.03, 0.365],
                       pos=[x, y, -0.405], material="table", contype=0, conaffinity=0, group=1)

    for name in OBJECTS:
        _add_object(world, name, OBJECT_SPECS[name])
    for name in CONTAINERS:
        _add_container(world, name, CONTAINER_SPECS[name])

    # front: where the operator stands, across the table facing the robot
    for name, pos, target, up in [
        ("front", (1.45, 0.0, 0.80), (0.28, 0.0, 0.16), (0, 0, 1)),
        ("overhead", (0.40, 0.0, 1.35), (0.40, 0.0, 0.0), (1, 0, 0)),
    ]:
        world.add_camera(name=name, pos=list(pos), quat=_look_at(pos, target, up).tolist(), fovy=50)

    world.add_light(name="key", pos=[0.6, -0.4, 1.6], dir=[-0.2, 0.25, -1.0], diffuse=[0.6, 0.6, 0.6],
                    specular=[0.1, 0.1, 0.1], castshadow=shadows)
    world.add_light(name="fill", pos=[1.2, 0.5, 1.2], dir=[-0.6, -0.3, -0.7], diffuse=[0.3, 0.3, 0.3],
                    specular=[0, 0, 0], castshadow=False)
    _draw_cylinders_as_meshes(spec)
    return spec


# Geom group the drawn-as-mesh cylinder primitives move to: hidden in MuJoCo's default view options (0-2 shown).
HIDDEN_GROUP = 3
_CYLINDER_STACKS = 2


def _cylinder_mesh(spec: mujoco.MjSpec, name: str, radius: float, half_length: float, slices: int) -> str:
    """A closed cylinder mesh along z: ``slices`` sides at the angles MuJoCo's primitive uses (so the same outline),
    :data:`_CYLINDER_STACKS` rings of side quads with radial normals, flat caps with their own vertices."""
    a = 2.0 * np.pi * np.arange(slices) / slices
    rim = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    rings = [np.column_stack([rim, np.full(slices, z)])
             for z in np.linspace(-half_length, half_length, _CYLINDER_STACKS + 1)]
    radial = np.column_stack([np.cos(a), np.sin(a), np.zeros(slices)])
    down, up = np.tile([0.0, 0.0, -1.0], (slices, 1)), np.tile([0.0, 0.0, 1.0], (slices, 1))
    verts = np.vstack(rings + [rings[0], rings[-1], [[0.0, 0.0, -half_length], [0.0, 0.0, half_length]]])
    normals = np.vstack([radial] * len(rings) + [down, up, [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]])
    n, faces = slices, []
    for k in range(_CYLINDER_STACKS):
        for i in range(n):
            j = (i + 1) % n
            faces += [[k * n + i, k * n + j, (k + 1) * n + j], [k * n + i, (k + 1) * n + j, (k + 1) * n + i]]
    low, high, centre = len(rings) * n, (len(rings) + 1) * n, (len(rings) + 2) * n
    for i in range(n):
        j = (i + 1) % n
        faces += [[centre, low + j, low + i], [centre + 1, high + i, high + j]]
    mesh = spec.add_mesh(name=name)
    mesh.uservert = verts.ravel().tolist()
    mesh.usernormal = normals.ravel().tolist()
    mesh.userface = mesh.userfacenormal = np.ravel(faces).tolist()
    return mesh.name


def _z_to(direction: np.ndarray) -> list[float]:
    """Quaternion turning +z onto ``direction``."""
    d = direction / np.linalg.norm(direction)
    axis, c = np.cross([0.0, 0.0, 1.0], d), float(d[2])
    if np.linalg.norm(axis) < 1e-12:
        return [1.0, 0.0, 0.0, 0.0] if c > 0 else [0.0, 1.0, 0.0, 0.0]
    q = np.concatenate([[1.0 + c], axis])
    return (q / np.linalg.norm(q)).tolist()


def _draw_cylinders_as_meshes(spec: mujoco.MjSpec) -> None:
    """Draw every cylinder of the cell as a mesh twin; the primitive stays, hidden, for the physics.

    MuJoCo draws a cylinder primitive ``numslices`` (28) around by ``numstacks`` (16) along its
    axis, ~1000 triangles, whose stacks only serve per-vertex lighting; on a software rasteriser
    the cell's eleven cylinders (robot links, the battery and the mouse's and battery's details)
    were ~15 % of a front-camera frame. The twin has the same sides at the same angles and two
    stacks (~170 triangles): frames change by at most 2 levels in 0.05 % of their pixels
    (``docs/env/profile.md``). Twins are massless and collide with nothing; the primitives keep
    their mass, inertia and contacts in :data:`HIDDEN_GROUP`, so the physics is the same bit for
    bit (``tests/navir_env/test_env_golden.py``).
    """
    slices = spec.visual.quality.numslices
    for geom in list(spec.geoms):
        if geom.type != GEOM.mjGEOM_CYLINDER:
            continue
        if np.isnan(geom.fromto[0]):
            pos, quat, half = list(geom.pos), list(geom.quat), float(geom.size[1])
        else:
            a, b = np.array(geom.fromto[:3]), np.array(geom.fromto[3:])
            pos, quat, half = ((a + b) / 2).tolist(), _z_to(b - a), float(np.linalg.norm(b - a) / 2)
        mesh = _cylinder_mesh(spec, f"{geom.name}_visual", float(geom.size[0]), half, slices)
        geom.parent.add_geom(name=f"{geom.name}_visual", type=GEOM.mjGEOM_MESH, meshname=mesh, pos=pos, quat=quat,
                             mass=0.0, contype=0, conaffinity=0, group=geom.group, rgba=list(geom.rgba))
        geom.group = HIDDEN_GROUP


@lru_cache(maxsize=2)
def _compiled_xml(shadows: bool) -> str:
    return build_spec(shadows).to_xml()


def build_model(shadows: bool = False) -> mujoco.MjModel:
    """A fresh compiled cell model (the XML is composed once per process and cached)."""
    return mujoco.MjModel.from_xml_string(_compiled_xml(bool(shadows)))


@dataclass(frozen=True)
class Layout:
    """Where things stand at the start of an episode.

    Attributes:
        objects: name -> (x, y, yaw) on the table, yaw in rad about +z.
        containers: name -> (x, y), containers axis-aligned.
    """

    objects: dict[str, tuple[float, float, float]]
    containers: dict[str, tuple[float, float]]

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        """JSON-ready: ``{"objects": {name: [x, y, yaw]}, "containers": {name: [x, y]}}``."""
        return {"objects": {n: [float(v) for v in p] for n, p in self.objects.items()},
                "containers": {n: [float(v) for v in p] for n, p in self.containers.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Layout:
        """The layout a :meth:`to_dict` mapping describes (numbers as floats; not checked: :func:`check_layout`).

        Raises:
            ValueError: ``d`` lacks ``objects`` or ``containers``, or an entry is not 3 (object) or 2
                (container) numbers.
        """
        if not isinstance(d, Mapping) or not {"objects", "containers"} <= set(d):
            raise EnvValueError("a layout is a mapping with 'objects' (name -> [x, y, yaw]) and 'containers' "
                             "(name -> [x, y])")
        return cls(objects={str(n): _numbers(f"objects.{n}", p, 3) for n, p in dict(d["objects"]).items()},
                   containers={str(n): _numbers(f"containers.{n}", p, 2) for n, p in dict(d["containers"]).items()})


def _numbers(where: str, value: Any, size: int) -> tuple:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise EnvValueError(f"layout {where}: expected {size} numbers, got {value!r}") from None
    if len(out) != size:
        raise EnvValueError(f"layout {where}: expected {size} numbers, got {value!r}")
    return out


def _rect_gap(a, half_a, b, half_b) -> float:
    """Distance between two axis-aligned rectangles (negative = overlap, by the smaller penetration)."""
    d = np.abs(np.asarray(a, float) - np.asarray(b, float)) - np.asarray(half_a) - np.asarray(half_b)
    return float(np.linalg.norm(np.maximum(d, 0.0))) if np.any(d > 0) else float(np.max(d))


def check_layout(layout: Layout) -> None:
    """Refuse a layout the cell cannot hold, naming what is wrong.

    A given layout (a reset's ``options["layout"]``, a real cell's calibration) must name
    every object of :data:`~navir_avsr.lang.grammar.OBJECTS` and container of
    ``CONTAINERS`` once, with finite coordinates; every footprint (an object's
    :attr:`ObjectSpec.radius`, a container's :attr:`ContainerSpec.outer`) must lie on the
    table top and overlap no other. Reach is not checked here: whether the arm gets
    there is the plan's business.

    Raises:
        ValueError: a missing or unknown name, a non-finite number, a footprint off the table
            or overlapping another (both named).
    """
    for kind, given, names in (("objects", layout.objects, OBJECTS), ("containers", layout.containers, CONTAINERS)):
        missing = [n for n in names if n not in given]
        unknown = [n for n in given if n not in names]
        if missing or unknown:
            raise EnvValueError(f"layout {kind}: missing {missing}, unknown {unknown}; expected exactly {names}")
        for n, p in given.items():
            if not all(math.isfinite(v) for v in p):
                raise EnvValueError(f"layout {kind}.{n}: non-finite coordinates {tuple(p)}")
    footprints: list[tuple[str, tuple[float, float], float | None, tuple[float, float] | None]] = [
        (n, (x, y), OBJECT_SPECS[n].radius, None) for n, (x, y, _) in layout.objects.items()]
    footprints += [(n, (x, y), None, CONTAINER_SPECS[n].outer) for n, (x, y) in layout.containers.items()]
    for n, c, r, half in footprints:
        extent = np.full(2, r) if half is None else np.asarray(half)
        if np.any(np.abs(np.asarray(c) - TABLE_CENTRE) + extent > np.asarray(TABLE_HALF)):
            raise EnvValueError(f"layout: {n} at ({c[0]:.3f}, {c[1]:.3f}) m is not on the table top")
    for i, (a, ca, ra, ha) in enumerate(footprints):
        for b, cb, rb, hb in footprints[i + 1:]:
            if ra is not None and rb is not None:
                gap = math.dist(ca, cb) - ra - rb
            elif ra is not None:
                gap = _circle_rect_gap(ca, ra, cb, hb)
            elif rb is not None:
                gap = _circle_rect_gap(cb, rb, ca, ha)
            else:
                gap = _rect_gap(ca, ha, cb, hb)
            if gap < 0.0:
                raise EnvValueError(f"layout: {a} and {b} overlap by {-gap * 1000:.0f} mm")


# Reachable with the gripper pointing down (checked by tests/navir_env/test_env_robot.py).
OBJECT_REGION = ((0.26, 0.56), (-0.26, 0.26))
CONTAINER_REGION_X = (0.32, 0.50)
CONTAINER_REGION_ABS_Y = (0.30, 0.40)
MAX_REACH = 0.60  # radial distance from the base axis
CLEARANCE = 0.025  # free gap between footprints, so the fingers fit in between


def _circle_rect_gap(p, r, centre, half) -> float:
    """Distance from a circle's boundary to an axis-aligned rectangle (negative = overlap)."""
    d = np.maximum(np.abs(np.asarray(p) - np.asarray(centre)) - np.asarray(half), 0.0)
    return float(np.linalg.norm(d)) - r


def sample_layout(rng: np.random.Generator, max_tries: int = 2000) -> Layout:
    """A random, seeded, non-overlapping, reachable layout.

    The box and the bin go to opposite sides (which side is random); objects
    fill the area in front of the robot with random yaw, at least
    :data:`CLEARANCE` apart from each other and from the containers.

    Raises:
        RuntimeError: if rejection sampling fails (it should not for this cell).
    """
    containers: dict[str, tuple[float, float]] = {}
    sides = (1.0, -1.0) if rng.random() < 0.5 else (-1.0, 1.0)
    for name, side in zip(CONTAINERS, sides):
        x = rng.uniform(*CONTAINER_REGION_X)
        y = side * rng.uniform(*CONTAINER_REGION_ABS_Y)
        containers[name] = (float(x), float(y))

    objects: dict[str, tuple[float, float, float]] = {}
    for name in OBJECTS:
        r = OBJECT_SPECS[name].radius
        for _ in range(max_tries):
            x = rng.uniform(*OBJECT_REGION[0])
            y = rng.uniform(*OBJECT_REGION[1])
            if math.hypot(x, y) > MAX_REACH:
                continue
            if any(math.hypot(x - ox, y - oy) < r + OBJECT_SPECS[o].radius + CLEARANCE
                   for o, (ox, oy, _) in objects.items()):
                continue
            if any(_circle_rect_gap((x, y), r, c, CONTAINER_SPECS[n].outer) < CLEARANCE
                   for n, c in containers.items()):
                continue
            objects[name] = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
            break
        else:
            raise EnvStateError(f"could not place {name} without overlap in {max_tries} tries")
    return Layout(objects=objects, containers=containers)


@dataclass
class Cell:
    """Handles into a compiled cell: where each object's state lives in ``MjData``.

    Args:
        model: a model from :func:`build_model`.
    """

    model: mujoco.MjModel
    object_qpos: dict[str, int] = field(init=False)
    object_qvel: dict[str, int] = field(init=False)
    object_body: dict[str, int] = field(init=False)
    container_mocap: dict[str, int] = field(init=False)
    container_body: dict[str, int] = field(init=False)
    object_geoms: dict[str, frozenset[int]] = field(init=False)
    container_geoms: dict[str, frozenset[int]] = field(init=False)
    _pose_qpos: np.ndarray = field(init=False, repr=False, compare=False)
    _pose_mocap: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.model
        self.object_qpos = {n: int(m.jnt_qposadr[m.joint(n).id]) for n in OBJECTS}
        self.object_qvel = {n: int(m.jnt_dofadr[m.joint(n).id]) for n in OBJECTS}
        self.object_body = {n: m.body(n).id for n in OBJECTS}
        self.container_body = {n: m.body(n).id for n in CONTAINERS}
        self.container_mocap = {n: int(m.body_mocapid[m.body(n).id]) for n in CONTAINERS}
        self.object_geoms = {n: frozenset(np.flatnonzero(m.geom_bodyid == b).tolist())
                             for n, b in self.object_body.items()}
        self.container_geoms = {n: frozenset(np.flatnonzero(m.geom_bodyid == b).tolist())
                                for n, b in self.container_body.items()}
        # poses() reads every row with one index each: qpos addresses (objects x 7), mocap ids (containers)
        self._pose_qpos = np.array([np.arange(a, a + 7) for a in self.object_qpos.values()])
        self._pose_mocap = np.array([self.container_mocap[n] for n in CONTAINERS])

    # -- writing state --------------------------------------------------------
    def set_object_pose(self, data: mujoco.MjData, name: str, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Teleport an object (free joint qpos) and zero its velocity; call ``mj_forward`` after."""
        a = self.object_qpos[name]
        data.qpos[a:a + 3] = pos
        data.qpos[a + 3:a + 7] = quat
        v = self.object_qvel[name]
        data.qvel[v:v + 6] = 0.0

    def place_on_table(self, data: mujoco.MjData, name: str, x: float, y: float, yaw: float = 0.0) -> None:
        """Put an object at rest on the table at (x, y) with the given yaw."""
        z = TABLE_TOP + OBJECT_SPECS[name].half_height
        self.set_object_pose(data, name, (x, y, z), yaw_quat(yaw))

    def set_container(self, data: mujoco.MjData, name: str, x: float, y: float) -> None:
        data.mocap_pos[self.container_mocap[name]] = (x, y, TABLE_TOP)
        data.mocap_quat[self.container_mocap[name]] = (1.0, 0.0, 0.0, 0.0)

    def apply_layout(self, data: mujoco.MjData, layout: Layout) -> None:
        """Write a layout into ``data`` and run ``mj_forward``."""
        for name, (x, y) in layout.containers.items():
            self.set_container(data, name, x, y)
        for name, (x, y, yaw) in layout.objects.items():
            self.place_on_table(data, name, x, y, yaw)
        mujoco.mj_forward(self.model, data)

    # -- reading state --------------------------------------------------------
    def object_pos(self, data: mujoco.MjData, name: str) -> np.ndarray:
        a = self.object_qpos[name]
        return data.qpos[a:a + 3].copy()

    def object_quat(self, data: mujoco.MjData, name: str) -> np.ndarray:
        a = self.object_qpos[name]
        return data.qpos[a + 3:a + 7].copy()

    def object_speed(self, data: mujoco.MjData, name: str) -> float:
        v = self.object_qvel[name]
        return float(np.linalg.norm(data.qvel[v:v + 3]))

    def container_pos(self, data: mujoco.MjData, name: str) -> np.ndarray:
        return data.mocap_pos[self.container_mocap[name]].copy()

    def object_poses(self, data: mujoco.MjData) -> np.ndarray:
        """(len(OBJECTS), 7) array of position + quaternion (free-joint qpos), in OBJECTS order; a copy."""
        return data.qpos[self._pose_qpos]

    def poses(self, data: mujoco.MjData) -> np.ndarray:
        """(len(OBJECTS) + len(CONTAINERS), 7) array of position + quaternion, objects then containers."""
        n = len(OBJECTS)
        out = np.empty((n + len(CONTAINERS), 7))
        out[:n] = data.qpos[self._pose_qpos]
        out[n:, :3] = data.mocap_pos[self._pose_mocap]
        out[n:, 3:] = data.mocap_quat[self._pose_mocap]
        return out


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about +z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
