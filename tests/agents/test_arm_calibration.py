"""The cell calibration: the template, the shipped example, validation that names the field, the frames."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from agents.arm.calibration import (
    POSE_TOLERANCE_MM,
    Calibration,
    CalibrationError,
    TableInBase,
    cell_calibration,
    cell_pose,
    load_calibration,
    shipped_calibration,
    write_calibration,
)
from navir_avsr.lang.grammar import CONTAINERS, OBJECTS, POSES, Command
from navir_env.robot import MAX_OPENING, EELimits, pose_tcp
from navir_env.scene import Layout, check_layout


@pytest.fixture(scope="module")
def template() -> dict:
    return cell_calibration().to_dict()


def test_shipped_example_is_the_template_and_round_trips(tmp_path, template):
    shipped = load_calibration(shipped_calibration())
    assert shipped == cell_calibration()  # the file in assets/ cannot drift from the code that writes it
    path = write_calibration(tmp_path / "cell.json")
    assert json.loads(path.read_text()) == template
    assert load_calibration(path) == shipped
    # the cell's own facts, not restated: names from the grammar, poses from the MJCF, the box from EELimits
    assert set(template["objects"]) == set(OBJECTS) and set(template["containers"]) == set(CONTAINERS)
    for name in POSES:
        assert np.allclose(template["poses"][name][:3], pose_tcp(name) * 1000.0, atol=1e-2)
    assert template["workspace"]["upper"] == pytest.approx([v * 1000 for v in EELimits().upper])


def test_missing_file_says_how_to_make_one(tmp_path):
    with pytest.raises(CalibrationError, match="navir run --write-calibration") as info:
        load_calibration(tmp_path / "nope.json")
    assert isinstance(info.value, ValueError)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="not a readable JSON"):
        load_calibration(bad)


def _edit(template: dict, path: tuple, value) -> dict:
    d = copy.deepcopy(template)
    node = d
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize("path, value, needle", [
    (("navir_calibration",), 2, "navir_calibration"),
    (("objects", "mouse"), KeyError, r"objects: missing \['mouse'\]"),
    (("objects", "banana"), [1.0, 2.0, 0.0], r"unknown \['banana'\]"),
    (("containers", "box"), [400.0], r"containers.box: expected a list of 2"),
    (("objects", "battery"), [450.0, "left", 0.0], r"objects.battery\[1\]: expected a finite number"),
    (("motion", "tcp_speed"), 300.0, r"motion.tcp_speed: 300 must lie in .*max_tcp_speed \(250\)"),
    (("motion", "max_tcp_speed"), 5000.0, r"motion.max_tcp_speed: 5000 is outside the xArm's range"),
    (("motion", "jerk"), 1.0, r"motion: .*unknown \['jerk'\]"),
    (("gripper", "closed"), 850.0, "same position"),
    (("gripper", "open"), 900.0, r"gripper.open: 900 is outside"),
    (("workspace", "lower"), [120.0, 600.0, 21.0], "lower y .* must be below upper y"),
    (("objects", "mouse"), [300.0, 10.0, 0.0], "overlap"),  # on top of the yellow cube
    (("containers", "bin"), [400.0, 900.0], "not on the table top"),
    (("poses", "home"), [250.0, 0.0, 450.0, 180.0, 0.0, 0.0], r"poses.home: .* 50.0 mm .* keyframe 'home'"),
    (("poses", "up"), [300.0, 0.0, 520.0, 150.0, 0.0, 0.0], "poses.up: the tool must point down"),
    (("table_in_base",), {"x": 0.0, "y": 0.0, "z": 0.0}, r"table_in_base: missing \['yaw'\]"),
    (("colour",), "blue", r"unknown keys \['colour'\]"),
    # every number bounded by the arm's reach and the table (a typo, metres for mm)
    (("workspace", "upper"), [1e12, 1e12, 1e12], r"workspace.upper\[0\]: 1e\+12 mm is beyond the xArm 6's reach "
                                                 r"\(700 mm from its base\)"),
    (("workspace", "lower"), [-1e12, -1e12, -1e12], r"workspace.lower\[0\]: -1e\+12 mm is beyond"),
    (("workspace", "upper"), [700.0, 550.0, 701.0], r"workspace.upper\[2\]: 701 mm is beyond"),
    (("workspace", "lower"), [120.0, -550.0, -50.0], r"workspace.lower\[2\]: -50 mm puts the box's floor 50 mm below "
                                                    r"the table top \(table_in_base.z 0\); the TCP must stay 21 mm "
                                                    r"above it .*make it 21 or more"),
    (("workspace", "lower"), [120.0, -550.0, 20.0], r"workspace.lower\[2\]: 20 mm .* only 20 mm above the table"),
    (("table_in_base", "z"), -1e12, r"table_in_base.z: -1e\+12 mm puts the table top beyond the xArm 6's reach"),
    (("table_in_base", "x"), 5000.0, r"table_in_base.x: 5000 mm puts the table frame's origin off the table top"),
    (("table_in_base", "yaw"), 400.0, r"table_in_base.yaw: 400 deg is outside -180 .. 180"),
    (("objects", "battery"), [450.0, 150.0, 720.0], r"objects.battery\[2\]: 720 deg is outside"),
    (("poses", "home"), [250.0, 0.0, 400.0, 180.0, 0.0, 360.0], r"poses.home\[5\]: 360 deg is outside"),
    (("poses", "up"), [1e6, 0.0, 520.0, 180.0, 0.0, 0.0], r"poses.up\[0\]: 1e\+06 mm is beyond the xArm 6's reach"),
    (("objects", "mouse"), [680.0, 300.0, 0.0], r"objects.mouse: its centre lies 743 mm from the arm's base axis .*"
                                                r"beyond the xArm 6's reach \(700 mm\)"),
])
def test_each_bad_field_is_named(template, path, value, needle):
    with pytest.raises(CalibrationError, match=needle):
        Calibration.from_dict(_edit(template, path, value))


def test_the_bounds_are_the_arms_and_the_tables_own(template):
    from navir_env.robot import REACH, TCP_FLOOR

    assert EELimits().upper[0] == REACH and EELimits().lower[2] == TCP_FLOOR  # the template's box is at them
    # the floor follows the table: 21 mm above a table top 12 mm below the base is 9 mm
    lowered = _edit(_edit(template, ("table_in_base", "z"), -12.0), ("workspace", "lower"), [120.0, -550.0, 9.0])
    lowered["poses"] = {n: list(cell_pose(n, TableInBase(z=-12.0))) for n in POSES}
    assert Calibration.from_dict(lowered).workspace.lower[2] == 9.0
    lowered["workspace"]["lower"][2] = 8.0
    with pytest.raises(CalibrationError, match=r"workspace.lower\[2\]: 8 mm .* only 20 mm above .* make it 9 or more"):
        Calibration.from_dict(lowered)


def test_file_errors_name_the_file(tmp_path, template):
    p = tmp_path / "cell.json"
    p.write_text(json.dumps(_edit(template, ("motion", "tcp_acc"), -1.0)))
    with pytest.raises(CalibrationError, match=rf"{p.name}: motion.tcp_acc"):
        load_calibration(p)


def test_table_frame_places_the_cell_and_the_table_height_shifts_targets(template):
    # The table frame turned 90 degrees and shifted: a table spot lands where Rz(90) p + t says.
    d = _edit(template, ("table_in_base",), {"x": 10.0, "y": -20.0, "z": -12.0, "yaw": 90.0})
    # cell (X, Y) = (-y + 10, x - 20): the table-frame spot of each is (Y + 20, 10 - X)
    d["objects"] = {n: [y + 20.0, 10.0 - x, yaw - 90.0] for n, (x, y, yaw) in template["objects"].items()}
    d["containers"] = {n: [y + 20.0, 10.0 - x] for n, (x, y) in template["containers"].items()}
    d["poses"] = {n: list(cell_pose(n, TableInBase(z=-12.0))) for n in POSES}
    cal = Calibration.from_dict(d)
    ref = cell_calibration().layout()
    got = cal.layout()
    for n in OBJECTS:
        assert np.allclose(got.objects[n][:2], ref.objects[n][:2], atol=1e-9), n
        assert math.isclose(got.objects[n][2], ref.objects[n][2], abs_tol=1e-9)
    for n in CONTAINERS:
        assert np.allclose(got.containers[n], ref.containers[n], atol=1e-9)
    # The cell's table top is z = 0; the real table top is 12 mm below the base: targets go 12 mm lower.
    pose = cal.to_base([0.3, 0.1, 0.025], math.radians(30.0))
    assert pose == pytest.approx((300.0, 100.0, 13.0, 180.0, 0.0, 30.0))
    assert np.allclose(cal.table_in_base.base_to_cell(pose[:3]), [0.3, 0.1, 0.025])
    # A home read at the keyframe's joints (not shifted) is 12 mm from the plans' home: over the tolerance.
    assert 12.0 > POSE_TOLERANCE_MM
    d["poses"]["home"] = list(cell_pose("home"))
    with pytest.raises(CalibrationError, match="poses.home: .* 12.0 mm"):
        Calibration.from_dict(d)


def test_gripper_pulses_map_the_cell_opening():
    cal = cell_calibration()
    assert cal.pulse(MAX_OPENING) == cal.gripper.open and cal.pulse(0.0) == cal.gripper.closed
    for opening in (0.0, 0.021, 0.05, MAX_OPENING):
        assert cal.opening(cal.pulse(opening)) == pytest.approx(opening)


def test_check_layout_refuses_what_the_cell_cannot_hold():
    ref = cell_calibration().layout()
    check_layout(ref)
    assert Layout.from_dict(ref.to_dict()) == ref
    with pytest.raises(ValueError, match="missing"):
        check_layout(Layout(objects={k: v for k, v in ref.objects.items() if k != "mouse"},
                            containers=dict(ref.containers)))
    with pytest.raises(ValueError, match="box and bin overlap"):
        check_layout(Layout(objects=dict(ref.objects), containers={"box": (0.4, 0.35), "bin": (0.4, 0.48)}))
    with pytest.raises(ValueError, match="non-finite"):
        check_layout(Layout(objects={**ref.objects, "mouse": (math.nan, 0.0, 0.0)}, containers=dict(ref.containers)))
    with pytest.raises(ValueError, match="expected 3 numbers"):
        Layout.from_dict({"objects": {"mouse": [0.1, 0.2]}, "containers": {}})


def test_reset_option_layout_places_the_cell_and_keeps_the_seed():
    import gymnasium as gym

    import navir_env  # noqa: F401
    from navir_env.obs import JOINT_POS, POSE_POS, object_row

    def clips(sentence, rng):
        return np.zeros(160, np.float32), np.zeros((1, 44, 88), np.uint8)

    env = gym.make("NavirCell-v0", clip_source=clips)
    try:
        layout = cell_calibration().layout()
        drawn, _ = env.reset(seed=7, options={"command": Command("pick", "mouse")})
        given, _ = env.reset(seed=7, options={"command": Command("pick", "mouse"), "layout": layout.to_dict()})
        for name, (x, y, _) in layout.objects.items():
            assert np.allclose(given["objects"][object_row(name), POSE_POS][:2], (x, y), atol=1e-6), name
        for name, (x, y) in layout.containers.items():
            assert np.allclose(given["objects"][object_row(name), POSE_POS][:2], (x, y), atol=1e-6), name
        assert not np.allclose(drawn["objects"], given["objects"])
        # the layout is still drawn, so the rest of the episode (here the start pose) is the seed's
        assert np.array_equal(drawn["robot"][JOINT_POS], given["robot"][JOINT_POS])
        again, _ = env.reset(seed=7, options={"command": Command("pick", "mouse")})
        assert np.array_equal(again["objects"], drawn["objects"])  # no layout: the seed's own draw
        with pytest.raises(ValueError, match="overlap"):
            env.reset(seed=0, options={"layout": Layout(objects={**layout.objects, "mouse": (0.3, 0.0, 0.0)},
                                                        containers=dict(layout.containers))})
        with pytest.raises(ValueError, match="a layout is a mapping"):
            env.reset(seed=0, options={"layout": 1})
    finally:
        env.close()
