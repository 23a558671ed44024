"""The cell calibration: where the real cell's things are, and what the arm may do there.

A real cell has no perception (the NAVIR cell had none either), so a JSON file
says where everything stands. Plans are made in the simulated cell laid out from
it (:mod:`agents.arm.plan`), checked against its limits (:mod:`agents.arm.safety`)
and sent in the arm's frame and units (:mod:`agents.arm.sdk`).

Frames. The *table frame* is the one the objects are measured in, on the table top:
x, y in mm and z up, its origin anywhere (a corner, a grid mark). ``table_in_base``
says where that frame lies in the arm's *base frame* (the SDK's): the base-frame
position of its origin (``x``, ``y``; ``z`` is the height of the table top, 0 for an
arm bolted on the table, -10 for one on a 10 mm plate) and the turn of its x axis
(``yaw``, degrees). The simulated cell is the base frame with the table top at
z = 0: a table-frame point ``p`` lies at ``Rz(yaw) p + (x, y)`` in the cell, and a cell
point at ``+ (0, 0, z)`` in the base frame. The box and the bin are modelled square
to the base frame; place them so.

The file (``"navir_calibration": 1``)::

    name            free text, shown in every plan
    table_in_base   {"x", "y", "z" (mm), "yaw" (deg)}
    objects         every object of the grammar: [x, y, yaw] in the table frame (mm, mm, deg)
    containers      the box and the bin: [x, y] of their centres in the table frame (mm)
    poses           home, up, ready: the arm's TCP pose there, [x, y, z, roll, pitch, yaw]
                    (base frame, mm, deg), as the pendant shows it
    motion          tcp_speed, tcp_acc: what moves are sent with (mm/s, mm/s^2);
                    max_tcp_speed, max_tcp_acc: the limits nothing may exceed
    gripper         open, closed: the gripper's positions (pulses) at full opening and shut;
                    speed (r/min)
    workspace       lower, upper: the box (base frame, mm) every TCP target must lie in

Every number is bounded by the cell (a number past these is a typo, or metres written
for mm): positions within the xArm 6's reach (:data:`navir_env.robot.REACH`) of
its base on every axis, object and container centres within it from the base axis, the
table frame's origin on the table top, the workspace floor at least
:data:`navir_env.robot.TCP_FLOOR` above the table top, angles in the SDK's
:data:`~agents.arm.sdk.ANGLE_RANGE`.

The poses are where every plan's ``go home`` / ``go up`` / ``go to ready`` takes the
arm: the keyframes of ``assets/xarm6/xarm6.xml``, which the simulated cell plans
with. The file cannot move them; it holds what the real arm reads at those joint
angles, and :func:`load_calibration` refuses one that disagrees with the model by
more than :data:`POSE_TOLERANCE_MM` / :data:`POSE_TOLERANCE_DEG` (a TCP offset that is
not the cell's, a table height that is wrong).

:func:`cell_calibration` is the simulated cell's own calibration (the shipped
``assets/calibration/sim_cell.json`` is it, written by :func:`write_calibration`),
the template ``navir run --write-calibration PATH`` starts a real cell from.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS, POSES
from navir_avsr.runtime.atomic import atomic_write

from .errors import ArmError
from .sdk import (
    ANGLE_RANGE,
    GRIPPER_PULSE_RANGE,
    GRIPPER_SPEED_RANGE,
    TCP_ACC_RANGE,
    TCP_SPEED_RANGE,
    Pose,
    tcp_pose,
    tool_down_error,
)

if TYPE_CHECKING:  # the scene loads MuJoCo; a calibration is read without it
    from navir_env.api import Layout

__all__ = [
    "CALIBRATION_VERSION",
    "POSE_TOLERANCE_MM",
    "POSE_TOLERANCE_DEG",
    "CalibrationError",
    "TableInBase",
    "Motion",
    "Gripper",
    "Workspace",
    "Calibration",
    "EXAMPLE_LAYOUT",
    "cell_calibration",
    "cell_pose",
    "load_calibration",
    "write_calibration",
    "shipped_calibration",
]

CALIBRATION_VERSION = 1
POSE_TOLERANCE_MM = 5.0
POSE_TOLERANCE_DEG = 2.0
# mm given to every bound on a length: the bounds are metres times 1000, which floats need not hit exactly
_SLACK_MM = 1e-6

#: The simulated cell's example layout (table frame = base frame, mm, mm, deg): three cubes in a row in front of
#: the arm, the ball, the mouse and the battery behind them, the box on the right and the bin on the left.
EXAMPLE_LAYOUT: dict[str, dict[str, tuple[float, ...]]] = {
    "objects": {"blue_cube": (300.0, -150.0, 0.0), "yellow_cube": (300.0, 0.0, 0.0),
                "green_cube": (300.0, 150.0, 0.0), "white_ball": (450.0, -150.0, 0.0),
                "mouse": (450.0, 0.0, 0.0), "battery": (450.0, 150.0, 90.0)},
    "containers": {"box": (400.0, -350.0), "bin": (400.0, 350.0)},
}


class CalibrationError(ArmError, ValueError):
    """A calibration file that is missing, unreadable or wrong; the message names the field."""


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CalibrationError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _numbers(where: str, value: Any, size: int) -> tuple[float, ...]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != size:
        raise CalibrationError(f"{where}: expected a list of {size} numbers, got {value!r}")
    return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))


def _keyed(d: Mapping[str, Any], key: str, names: Sequence[str], what: str) -> Mapping[str, Any]:
    """``d[key]``, an object with exactly the keys ``names`` (``what`` describes them in the error)."""
    value = d.get(key)
    if not isinstance(value, Mapping):
        raise CalibrationError(f"{key}: expected an object {what} {', '.join(names)}, got {value!r}")
    missing = [n for n in names if n not in value]
    unknown = [n for n in value if n not in names]
    if missing or unknown:
        raise CalibrationError(f"{key}: missing {missing}, unknown {unknown}; expected exactly {list(names)}")
    return value


def _section(d: Mapping[str, Any], key: str, fields: Sequence[str]) -> dict[str, float]:
    value = _keyed(d, key, fields, "with")
    return {f: _number(f"{key}.{f}", value[f]) for f in fields}


def _named(d: Mapping[str, Any], key: str, names: Sequence[str], size: int) -> dict[str, tuple[float, ...]]:
    value = _keyed(d, key, names, "naming")
    return {n: _numbers(f"{key}.{n}", value[n], size) for n in names}


@dataclass(frozen=True)
class TableInBase:
    """Where the table frame lies in the arm's base frame (see the module docstring): mm and degrees."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0

    def table_to_cell(self, x_mm: float, y_mm: float, yaw_deg: float = 0.0) -> tuple[float, float, float]:
        """A table-frame spot (mm, mm, deg) in the simulated cell: (x, y) in m and the yaw in rad."""
        c, s = math.cos(math.radians(self.yaw)), math.sin(math.radians(self.yaw))
        x = c * x_mm - s * y_mm + self.x
        y = s * x_mm + c * y_mm + self.y
        return x / 1000.0, y / 1000.0, math.radians(yaw_deg + self.yaw)

    def cell_to_base(self, pos_m: Sequence[float]) -> np.ndarray:
        """A simulated-cell point (m) in the arm's base frame (mm)."""
        return np.asarray(pos_m, float) * 1000.0 + np.array([0.0, 0.0, self.z])

    def base_to_cell(self, pos_mm: Sequence[float]) -> np.ndarray:
        """A base-frame point (mm) in the simulated cell (m): the inverse of :meth:`cell_to_base`."""
        return (np.asarray(pos_mm, float) - np.array([0.0, 0.0, self.z])) / 1000.0


@dataclass(frozen=True)
class Motion:
    """Cartesian speed and acceleration: what moves are sent with, and the limits (mm/s, mm/s^2)."""

    tcp_speed: float
    tcp_acc: float
    max_tcp_speed: float
    max_tcp_acc: float


@dataclass(frozen=True)
class Gripper:
    """The gripper's positions (SDK pulses) when fully open (the cell's full opening) and shut, and its speed."""

    open: float
    closed: float
    speed: float

    @property
    def pulse_range(self) -> tuple[float, float]:
        return (min(self.open, self.closed), max(self.open, self.closed))


@dataclass(frozen=True)
class Workspace:
    """The box (base frame, mm) every TCP target must lie in."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def outside(self, xyz: Sequence[float]) -> str:
        """Why ``xyz`` (mm) is outside the box, e.g. ``"x 812.0 > 700.0"``; empty when it is inside."""
        out = []
        for axis, v, lo, hi in zip("xyz", xyz, self.lower, self.upper):
            if v < lo - 1e-6:
                out.append(f"{axis} {v:.1f} < {lo:.1f}")
            elif v > hi + 1e-6:
                out.append(f"{axis} {v:.1f} > {hi:.1f}")
        return ", ".join(out)


@dataclass(frozen=True)
class Calibration:
    """A validated cell calibration (build with :func:`load_calibration` or :meth:`from_dict`).

    Attributes:
        objects: name -> (x, y, yaw) in the table frame (mm, mm, deg).
        containers: name -> (x, y) in the table frame (mm).
        poses: name -> TCP pose in the base frame (:data:`~agents.arm.sdk.Pose`).
        source: the file it was read from, if any.
    """

    name: str
    table_in_base: TableInBase
    objects: Mapping[str, tuple[float, ...]]
    containers: Mapping[str, tuple[float, ...]]
    poses: Mapping[str, tuple[float, ...]]
    motion: Motion
    gripper: Gripper
    workspace: Workspace
    source: str | None = field(default=None, compare=False)

    # -- frames and units ----------------------------------------------------------------
    def layout(self) -> Layout:
        """The simulated cell's :class:`~navir_env.scene.Layout` (m, rad) of these positions."""
        from navir_env.api import Layout

        t = self.table_in_base
        objects = {n: t.table_to_cell(x, y, yaw) for n, (x, y, yaw) in self.objects.items()}
        containers = {n: t.table_to_cell(x, y)[:2] for n, (x, y) in self.containers.items()}
        return Layout(objects=objects, containers=containers)

    def to_base(self, pos_m: Sequence[float], yaw_rad: float) -> Pose:
        """A simulated-cell TCP target (m, rad) as the SDK pose the arm is sent."""
        return tcp_pose(self.table_in_base.cell_to_base(pos_m), yaw_rad)

    def pulse(self, opening_m: float) -> float:
        """The gripper position (pulses) of an opening (m, 0 .. the cell's full opening)."""
        from navir_env.api import MAX_OPENING

        g = self.gripper
        return g.closed + (g.open - g.closed) * float(np.clip(opening_m / MAX_OPENING, 0.0, 1.0))

    def opening(self, pulse: float) -> float:
        """The opening (m) of a gripper position (pulses): the inverse of :meth:`pulse`."""
        from navir_env.api import MAX_OPENING

        g = self.gripper
        return float(np.clip((pulse - g.closed) / (g.open - g.closed), 0.0, 1.0)) * MAX_OPENING

    # -- the file --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        t, m, g, w = self.table_in_base, self.motion, self.gripper, self.workspace
        return {
            "navir_calibration": CALIBRATION_VERSION,
            "name": self.name,
            "table_in_base": {"x": t.x, "y": t.y, "z": t.z, "yaw": t.yaw},
            "objects": {n: list(v) for n, v in self.objects.items()},
            "containers": {n: list(v) for n, v in self.containers.items()},
            "poses": {n: list(p) for n, p in self.poses.items()},
            "motion": {"tcp_speed": m.tcp_speed, "tcp_acc": m.tcp_acc, "max_tcp_speed": m.max_tcp_speed,
                       "max_tcp_acc": m.max_tcp_acc},
            "gripper": {"open": g.open, "closed": g.closed, "speed": g.speed},
            "workspace": {"lower": list(w.lower), "upper": list(w.upper)},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str | None = None) -> Calibration:
        """Validate a calibration mapping (the JSON file's content).

        Raises:
            CalibrationError: naming the field: a wrong version, a missing or unknown key or name, a
                value that is not a finite number, limits out of order or past the xArm's own, a
                position beyond the xArm 6's reach or a table origin off the table, an angle outside
                ``ANGLE_RANGE``, a workspace floor less than ``TCP_FLOOR`` above the table, a layout
                the cell cannot hold or the arm cannot reach, a pose that is not the cell's.
        """
        if not isinstance(d, Mapping):
            raise CalibrationError(f"a calibration is a JSON object, got {type(d).__name__}")
        keys = ("navir_calibration", "name", "table_in_base", "objects", "containers", "poses", "motion", "gripper",
                "workspace")
        unknown = [k for k in d if k not in keys]
        if unknown:
            raise CalibrationError(f"unknown keys {unknown}; expected {list(keys)}")
        if d.get("navir_calibration") != CALIBRATION_VERSION:
            raise CalibrationError(f"navir_calibration: expected {CALIBRATION_VERSION} (this navir's format), got "
                                   f"{d.get('navir_calibration')!r}")
        name = d.get("name")
        if not isinstance(name, str) or not name.strip():
            raise CalibrationError(f"name: expected a non-empty string, got {name!r}")
        cal = cls(
            name=name.strip(),
            table_in_base=TableInBase(**_section(d, "table_in_base", ("x", "y", "z", "yaw"))),
            objects=_named(d, "objects", OBJECTS, 3),
            containers=_named(d, "containers", CONTAINERS, 2),
            poses=_named(d, "poses", POSES, 6),
            motion=Motion(**_section(d, "motion", ("tcp_speed", "tcp_acc", "max_tcp_speed", "max_tcp_acc"))),
            gripper=Gripper(**_section(d, "gripper", ("open", "closed", "speed"))),
            workspace=_workspace(d.get("workspace")),
            source=source,
        )
        cal._check()
        return cal

    def _check(self) -> None:
        self._check_bounds()
        m = self.motion
        for key, value, hi_key, (lo, hi) in (("tcp_speed", m.tcp_speed, "max_tcp_speed", TCP_SPEED_RANGE),
                                             ("tcp_acc", m.tcp_acc, "max_tcp_acc", TCP_ACC_RANGE)):
            limit = getattr(m, hi_key)
            if not lo <= limit <= hi:
                raise CalibrationError(f"motion.{hi_key}: {limit:g} is outside the xArm's range {lo:g} .. {hi:g}")
            if not lo <= value <= limit:
                raise CalibrationError(f"motion.{key}: {value:g} must lie in {lo:g} .. motion.{hi_key} ({limit:g})")
        g = self.gripper
        for key, value in (("open", g.open), ("closed", g.closed)):
            if not GRIPPER_PULSE_RANGE[0] <= value <= GRIPPER_PULSE_RANGE[1]:
                raise CalibrationError(f"gripper.{key}: {value:g} is outside the gripper's range "
                                       f"{GRIPPER_PULSE_RANGE[0]:g} .. {GRIPPER_PULSE_RANGE[1]:g} pulses")
        if g.open == g.closed:
            raise CalibrationError("gripper: open and closed are the same position")
        if not GRIPPER_SPEED_RANGE[0] <= g.speed <= GRIPPER_SPEED_RANGE[1]:
            raise CalibrationError(f"gripper.speed: {g.speed:g} is outside {GRIPPER_SPEED_RANGE[0]:g} .. "
                                   f"{GRIPPER_SPEED_RANGE[1]:g} r/min")
        from navir_env.api import REACH, check_layout

        layout = self.layout()
        try:
            check_layout(layout)
        except ValueError as exc:
            raise CalibrationError(f"objects/containers: {exc} (in the cell, after table_in_base)") from None
        # On the table is not enough: a centre out of the arm's reach could never be gripped or put into.
        for kind, spots in (("objects", layout.objects), ("containers", layout.containers)):
            for n, spot in spots.items():
                off = math.hypot(spot[0], spot[1]) * 1000.0
                if off > REACH * 1000.0 + _SLACK_MM:
                    raise CalibrationError(f"{kind}.{n}: its centre lies {off:.0f} mm from the arm's base axis (after "
                                           f"table_in_base), beyond the xArm 6's reach ({REACH * 1000.0:g} mm)")
        for name in POSES:
            self._check_pose(name)

    def _check_bounds(self) -> None:
        """Every number where the cell can have it (a number past these is a typo, or metres written for mm).

        Positions within the xArm 6's reach (:data:`navir_env.robot.REACH`) of its base on every axis, the
        table frame's origin on the cell's table top, the workspace box's floor at least
        :data:`navir_env.robot.TCP_FLOOR` above the table top (the finger pads reach below the TCP), every
        angle in the SDK's :data:`~agents.arm.sdk.ANGLE_RANGE`.
        """
        from navir_env.api import REACH, TABLE_CENTRE, TABLE_HALF, TCP_FLOOR

        reach, floor = REACH * 1000.0, TCP_FLOOR * 1000.0
        t = self.table_in_base
        for axis, v, centre, half in (("x", t.x, TABLE_CENTRE[0], TABLE_HALF[0]), ("y", t.y, TABLE_CENTRE[1],
                                                                                   TABLE_HALF[1])):
            lo, hi = (centre - half) * 1000.0, (centre + half) * 1000.0
            if not lo - _SLACK_MM <= v <= hi + _SLACK_MM:
                raise CalibrationError(f"table_in_base.{axis}: {v:g} mm puts the table frame's origin off the table "
                                       f"top ({axis} {lo:g} .. {hi:g} mm in the base frame)")
        if not -reach - _SLACK_MM <= t.z <= reach + _SLACK_MM:
            raise CalibrationError(f"table_in_base.z: {t.z:g} mm puts the table top beyond the xArm 6's reach "
                                   f"({reach:g} mm from its base)")
        angles = [("table_in_base.yaw", t.yaw)] + [(f"objects.{n}[2]", p[2]) for n, p in self.objects.items()]
        for n, pose in self.poses.items():
            angles += [(f"poses.{n}[{i}]", v) for i, v in enumerate(pose[3:], 3)]
            for i, v in enumerate(pose[:3]):
                _within_reach(f"poses.{n}[{i}]", v, reach)
        for where, v in angles:
            if not ANGLE_RANGE[0] <= v <= ANGLE_RANGE[1]:
                raise CalibrationError(f"{where}: {v:g} deg is outside {ANGLE_RANGE[0]:g} .. {ANGLE_RANGE[1]:g}")
        w = self.workspace
        for key, corner in (("lower", w.lower), ("upper", w.upper)):
            for i, v in enumerate(corner):
                _within_reach(f"workspace.{key}[{i}]", v, reach)
        above = w.lower[2] - t.z
        if above < floor - _SLACK_MM:
            where = f"{-above:g} mm below" if above < 0 else f"only {above:g} mm above"
            raise CalibrationError(f"workspace.lower[2]: {w.lower[2]:g} mm puts the box's floor {where} the table top "
                                   f"(table_in_base.z {t.z:g}); the TCP must stay {floor:g} mm above it (the finger "
                                   f"pads reach below the TCP): make it {t.z + floor:g} or more")

    def _check_pose(self, name: str) -> None:
        given = self.poses[name]
        if tool_down_error(given) > POSE_TOLERANCE_DEG:
            raise CalibrationError(f"poses.{name}: the tool must point down (roll 180, pitch 0), got roll "
                                   f"{given[3]:g}, pitch {given[4]:g}")
        model = cell_pose(name, self.table_in_base)
        off = float(np.linalg.norm(np.subtract(given[:3], model[:3])))
        turn = abs((given[5] - model[5] + 180.0) % 360.0 - 180.0)
        if off > POSE_TOLERANCE_MM or turn > POSE_TOLERANCE_DEG:
            raise CalibrationError(
                f"poses.{name}: {_fmt(given)} is {off:.1f} mm and {turn:.1f} deg from where the plans' "
                f"'{name}' takes the arm, {_fmt(model)} (the keyframe '{name}' of assets/xarm6/xarm6.xml, through "
                f"table_in_base.z); check the arm's TCP offset and the table height")


def _within_reach(where: str, value: float, reach_mm: float) -> None:
    if abs(value) > reach_mm + _SLACK_MM:
        raise CalibrationError(f"{where}: {value:g} mm is beyond the xArm 6's reach ({reach_mm:g} mm from its base)")


def _fmt(pose: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.1f}" for v in pose) + "]"


def _workspace(value: Any) -> Workspace:
    if not isinstance(value, Mapping) or set(value) != {"lower", "upper"}:
        raise CalibrationError(f"workspace: expected an object with lower and upper, got {value!r}")
    lower = _numbers("workspace.lower", value["lower"], 3)
    upper = _numbers("workspace.upper", value["upper"], 3)
    for axis, lo, hi in zip("xyz", lower, upper):
        if lo >= hi:
            raise CalibrationError(f"workspace: lower {axis} ({lo:g}) must be below upper {axis} ({hi:g})")
    return Workspace(lower, upper)  # type: ignore[arg-type]


def cell_pose(name: str, table_in_base: TableInBase = TableInBase()) -> Pose:
    """Where the plans' ``name`` pose puts the TCP, as an SDK pose in the base frame."""
    import mujoco

    from navir_env.api import Arm, pose_q, robot_model

    m = robot_model()
    d = mujoco.MjData(m)
    arm = Arm(m)
    arm.set_state(d, pose_q(name))
    mujoco.mj_kinematics(m, d)
    return tcp_pose(table_in_base.cell_to_base(arm.tcp_pos(d)), arm.tcp_yaw(d))


def cell_calibration() -> Calibration:
    """The simulated cell's calibration: :data:`EXAMPLE_LAYOUT`, the table frame = the base frame, the cell's
    poses, the controller's workspace (:class:`~navir_env.robot.EELimits`), moderate speeds."""
    from navir_env.api import EELimits

    lim = EELimits()
    d = {
        "navir_calibration": CALIBRATION_VERSION,
        "name": "simulated NAVIR cell (NavirCell-v0)",
        "table_in_base": {"x": 0.0, "y": 0.0, "z": 0.0, "yaw": 0.0},
        "objects": {n: list(v) for n, v in EXAMPLE_LAYOUT["objects"].items()},
        "containers": {n: list(v) for n, v in EXAMPLE_LAYOUT["containers"].items()},
        "poses": {n: [round(v, 3) for v in cell_pose(n)] for n in POSES},
        "motion": {"tcp_speed": 100.0, "tcp_acc": 1000.0, "max_tcp_speed": 250.0, "max_tcp_acc": 2500.0},
        "gripper": {"open": 850.0, "closed": 0.0, "speed": 1500.0},
        "workspace": {"lower": [round(v * 1000.0, 3) for v in lim.lower],
                      "upper": [round(v * 1000.0, 3) for v in lim.upper]},
    }
    return Calibration.from_dict(d)


def shipped_calibration() -> Path:
    """The shipped example, ``assets/calibration/sim_cell.json`` (the simulated cell's calibration)."""
    from navir_env.api import asset_path

    return Path(asset_path("calibration", "sim_cell.json"))


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read and validate a calibration file.

    Raises:
        CalibrationError: the file is missing (the message says how to write one), not JSON, or
            wrong (:meth:`Calibration.from_dict`).
    """
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"no calibration file {p}: write a template with 'navir run --write-calibration {p}', "
                               f"then measure the cell into it (docs/arm.md)")
    try:
        d = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{p}: not a readable JSON file ({exc})") from None
    try:
        return Calibration.from_dict(d, source=str(p))
    except CalibrationError as exc:
        raise CalibrationError(f"{p}: {exc}") from None


def write_calibration(path: str | os.PathLike, calibration: Calibration | None = None) -> Path:
    """Write a calibration (default: :func:`cell_calibration`, the template) as indented JSON, atomically."""
    cal = calibration if calibration is not None else cell_calibration()
    p = Path(path)
    # one line per list of numbers, so a pose or a position reads as one
    text = re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]",
                  json.dumps(cal.to_dict(), indent=2)) + "\n"
    atomic_write(p, lambda tmp: tmp.write_text(text))
    return p
