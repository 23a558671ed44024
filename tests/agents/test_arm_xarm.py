"""The xArm driver over the fake arm: what it sends, and how every fault stops the arm with the reason.

The fake (:class:`agents.arm.fake.FakeXArm`) is held to the SDK's contract here too:
its names and argument names are checked against ``xarm.wrapper.XArmAPI`` when the
optional SDK is installed.
"""

from __future__ import annotations

import dataclasses
import inspect
import math

import pytest

from agents.arm.calibration import Calibration, cell_calibration
from agents.arm.fake import COLLISION_ERROR, METHODS, FakeXArm, FaultSpecError
from agents.arm.plan import Grip, Move, Planner
from agents.arm.safety import UnsafePlanError
from agents.arm.sdk import (
    ERROR_BOUNDARY,
    HAS_ERROR,
    NOT_CONNECTED,
    NOT_READY,
    OK,
    OUT_OF_RANGE,
    STATE_STOPPED,
    tcp_offset_mm,
)
from agents.arm.xarm import INSTALL_HINT, ArmFault, XArmDriver
from navir_avsr.lang.grammar import Command


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return cell_calibration()


@pytest.fixture(scope="module")
def plan(cal):
    with Planner(cal) as planner:
        return planner.plan(Command("move", "yellow_cube", "box"))


def _ready_fake(cal, **kw) -> FakeXArm:
    fake = FakeXArm("fake", calibration=cal, **kw)
    assert fake.motion_enable(True) == OK and fake.set_mode(0) == OK and fake.set_state(0) == OK
    return fake


# -- the fake itself -------------------------------------------------------------------------------
def test_fake_follows_the_sdk_return_conventions(cal):
    fake = FakeXArm("fake", calibration=cal)
    home = cal.poses["home"]
    assert fake.get_position() == (OK, pytest.approx(list(home)))
    code, rad = fake.get_position(is_radian=True)
    assert code == OK and rad[3] == pytest.approx(math.pi)
    assert fake.set_position(300, 0, 300, 180, 0, 0, speed=100, mvacc=1000, wait=True) == NOT_READY  # not enabled
    assert fake.motion_enable(True) == OK and fake.set_mode(0) == OK and fake.set_state(0) == OK
    assert fake.set_position(300, 0, 300, 180, 0, 0, speed=100, mvacc=1000, wait=True) == OK
    assert fake.position[:3] == [300.0, 0.0, 300.0]
    assert fake.set_position(z=250, speed=100, mvacc=1000) == OK and fake.position[:3] == [300.0, 0.0, 250.0]
    assert fake.set_position(300, 0, 250, 190, 0, 0, speed=100, mvacc=1000) == OUT_OF_RANGE
    assert fake.emergency_stop() is None and fake.state == STATE_STOPPED
    assert fake.set_position(300, 0, 300, 180, 0, 0, speed=100, mvacc=1000) == NOT_READY
    fake.disconnect()
    assert fake.set_position(300, 0, 300, 180, 0, 0) == NOT_CONNECTED and fake.get_position()[0] == NOT_CONNECTED
    assert [c["method"] for c in fake.calls][:2] == ["get_position", "get_position"]
    assert fake.violations == []


@pytest.mark.parametrize("call, kind", [
    (dict(x=300, y=0, z=10, roll=180, pitch=0, yaw=0, speed=100, mvacc=1000), "workspace"),  # below the box
    (dict(x=300, y=0, z=300, roll=180, pitch=0, yaw=0, speed=300, mvacc=1000), "tcp_speed"),
    (dict(x=300, y=0, z=300, roll=180, pitch=0, yaw=0, speed=100, mvacc=9000), "tcp_acc"),
    (dict(x=690, y=540, z=30, roll=180, pitch=0, yaw=0, speed=100, mvacc=1000), "joint_limits"),
    (dict(x=300, y=0, z=300, roll=160, pitch=0, yaw=0, speed=100, mvacc=1000), "orientation"),
])
def test_fake_enforces_the_limits_as_a_controller_error(cal, call, kind):
    fake = _ready_fake(cal)
    before = list(fake.position)
    assert fake.set_position(**call, wait=True) == HAS_ERROR
    assert [v["kind"] for v in fake.violations] == [kind]
    assert fake.error_code and fake.state == STATE_STOPPED and fake.position == before  # it did not move
    assert fake.set_position(300, 0, 300, 180, 0, 0, speed=100, mvacc=1000) == HAS_ERROR  # until cleared
    assert fake.clean_error() == OK and fake.set_state(0) == OK
    assert fake.set_position(300, 0, 300, 180, 0, 0, speed=100, mvacc=1000) == OK


def test_fake_gripper_range_and_injected_faults(cal):
    fake = _ready_fake(cal)
    assert fake.set_gripper_position(400, wait=True) == OK and fake.get_gripper_position() == (OK, 400.0)
    assert fake.set_gripper_position(900, wait=True) == HAS_ERROR and fake.error_code == ERROR_BOUNDARY
    fake = _ready_fake(cal, fail_on=("set_position", 2))
    assert fake.set_position(300, 0, 300, 180, 0, 0, speed=100, mvacc=1000) == OK
    assert fake.set_position(300, 0, 250, 180, 0, 0, speed=100, mvacc=1000) == HAS_ERROR
    assert fake.error_code == COLLISION_ERROR
    fake = _ready_fake(cal, drop_on=("set_gripper_position", 1))
    assert fake.set_gripper_position(0) == NOT_CONNECTED and not fake.connected
    fake = _ready_fake(cal, raise_on=("get_position", 1))
    with pytest.raises(ConnectionResetError):
        fake.get_position()


@pytest.mark.parametrize("faults, needle", [
    ({"fail_on": ("set_postion", 1)}, "fail_on: the fake xArm has no method 'set_postion' (did you mean "
                                      "'set_position'?); its methods are connect,"),
    ({"drop_on": ("teleport", 1)}, "drop_on: the fake xArm has no method 'teleport'; its methods are"),
    ({"raise_on": ("get_position", 0)}, "raise_on: the call number must be a whole number from 1"),
])
def test_a_fault_that_could_never_fire_is_refused(cal, faults, needle):
    with pytest.raises(FaultSpecError) as info:
        FakeXArm(calibration=cal, **faults)
    assert needle in str(info.value) and isinstance(info.value, ValueError)


def test_every_method_of_the_fake_can_carry_a_fault(cal):
    # METHODS is what a fault may name: exactly the SDK calls the fake has (motions() reads its record)
    public = {n for n, v in vars(FakeXArm).items() if callable(v) and not n.startswith("_")}
    assert set(METHODS) == public - {"motions"} and len(METHODS) == len(set(METHODS))
    for name in METHODS:
        FakeXArm(calibration=cal, fail_on=(name, 1))


def test_fake_matches_the_real_sdk_names_and_arguments(cal):
    wrapper = pytest.importorskip("xarm.wrapper", reason="the optional xarm extra (xarm-python-sdk) is not installed")
    real = wrapper.XArmAPI
    fake = FakeXArm
    for name in METHODS:
        want = [p for p in inspect.signature(getattr(real, name)).parameters if p not in ("self", "kwargs")]
        have = [p for p in inspect.signature(getattr(fake, name)).parameters if p not in ("self", "kwargs")]
        assert have == want, name
    for prop in ("connected", "error_code", "warn_code", "has_error", "has_warn", "has_err_warn", "state", "mode",
                 "position", "angles", "tcp_offset", "default_is_radian"):
        assert isinstance(inspect.getattr_static(real, prop), property), prop
        assert isinstance(inspect.getattr_static(fake, prop), property), prop


# -- the driver --------------------------------------------------------------------------------------
def _methods(fake: FakeXArm) -> list[str]:
    return [c["method"] for c in fake.calls]


def test_driver_prepares_then_sends_each_step_in_sdk_units(cal, plan):
    fake = FakeXArm("fake", calibration=cal)
    log: list[dict] = []
    driver = XArmDriver(fake, cal, log=log.append)
    driver.prepare()
    assert _methods(fake)[:3] == ["motion_enable", "set_mode", "set_state"]
    result = driver.execute(plan)
    assert result["steps_sent"] == len(plan.steps) and fake.violations == []
    sent = fake.motions()
    assert len(sent) == len(plan.steps)
    for call, step in zip(sent, plan.steps):
        if isinstance(step, Move):
            a = call["args"]
            assert call["method"] == "set_position" and a["wait"] is True and a["is_radian"] is False
            assert [a[k] for k in ("x", "y", "z", "roll", "pitch", "yaw")] == list(step.pose)
            assert (a["speed"], a["mvacc"]) == (step.speed, step.acc)
        else:
            assert call["method"] == "set_gripper_position" and call["args"]["pos"] == step.pulse
    assert fake.position == pytest.approx(list(plan.moves[-1].pose))
    assert [e["call"] for e in log] == _methods(fake)  # every SDK call is logged
    assert all(e["returned"] in (0, None) or isinstance(e["returned"], str) for e in log)


@pytest.mark.parametrize("fault, where, needle", [
    ({"fail_on": ("set_position", 3)}, "set_position", r"step \d+: set_position returned code 1 .*C31 collision"),
    ({"drop_on": ("set_gripper_position", 2)}, "set_gripper_position", r"not connected.*connection is down"),
    ({"raise_on": ("set_position", 4)}, "set_position", r"the SDK raised ConnectionResetError"),
])
def test_any_sdk_fault_stops_the_arm_and_says_why(cal, plan, fault, where, needle):
    fake = FakeXArm("fake", calibration=cal, **fault)
    driver = XArmDriver(fake, cal)
    driver.prepare()
    with pytest.raises(ArmFault, match=needle) as info:
        driver.execute(plan)
    exc = info.value
    assert exc.stopped and isinstance(exc, RuntimeError) and "emergency_stop() sent" in exc.reason
    methods = _methods(fake)
    assert methods[-1] == "emergency_stop"
    # nothing was sent after the failing call
    failing = [i for i, c in enumerate(fake.calls) if c["method"] == where][-1]
    assert methods[failing + 1:] == ["emergency_stop"]
    assert exc.step is not None and 0 <= exc.step < len(plan.steps)


def test_driver_refuses_before_moving(cal, plan):
    # a controller error present from the start: refused, nothing enabled, no stop needed
    fake = FakeXArm("fake", calibration=cal, error_code=22)
    with pytest.raises(ArmFault, match="C22 self-collision") as info:
        XArmDriver(fake, cal).prepare()
    assert not info.value.stopped and _methods(fake) == []
    # the arm's TCP offset is not the cell's: every target would put the flange at the fingertips
    fake = FakeXArm("fake", calibration=cal, tcp_offset=[0, 0, 0, 0, 0, 0])
    with pytest.raises(ArmFault, match="TCP offset"):
        XArmDriver(fake, cal).prepare()
    assert "set_position" not in _methods(fake)
    assert list(FakeXArm("fake", calibration=cal).tcp_offset) == list(tcp_offset_mm())
    # the arm stands outside the workspace box: the first move would start there
    fake = FakeXArm("fake", calibration=cal, start_pose=(300.0, 0.0, 700.0, 180.0, 0.0, 0.0))
    driver = XArmDriver(fake, cal)
    driver.prepare()
    with pytest.raises(ArmFault, match="outside the workspace box .*jog it inside"):
        driver.execute(plan)
    assert "set_position" not in _methods(fake) and "emergency_stop" not in _methods(fake)
    # an unsafe plan: nothing of it is sent
    fake = FakeXArm("fake", calibration=cal)
    driver = XArmDriver(fake, cal)
    driver.prepare()
    steps = list(plan.steps)
    k = max(i for i, s in enumerate(steps) if isinstance(s, Move))
    steps[k] = dataclasses.replace(steps[k], speed=cal.motion.max_tcp_speed * 2)
    with pytest.raises(UnsafePlanError, match=f"step {k}: speed"):
        driver.execute(dataclasses.replace(plan, steps=tuple(steps)))
    assert not fake.motions()


def test_ctrl_c_stops_the_arm(cal, plan):
    class Interrupting(FakeXArm):
        def set_gripper_position(self, *a, **k):
            raise KeyboardInterrupt

    fake = Interrupting("fake", calibration=cal)
    driver = XArmDriver(fake, cal)
    driver.prepare()
    with pytest.raises(ArmFault, match=r"interrupted \(Ctrl-C\) at step 0; emergency_stop\(\) sent"):
        driver.execute(plan)
    assert _methods(fake)[-1] == "emergency_stop"
    assert any(isinstance(s, Grip) for s in plan.steps)


def test_open_without_the_sdk_or_the_arm(cal, monkeypatch):
    try:
        import xarm.wrapper  # noqa: F401
    except ImportError:
        with pytest.raises(ArmFault, match="pip install 'navir\\[xarm\\]'") as info:
            XArmDriver.open("192.0.2.1", cal)
        assert info.value.reason == INSTALL_HINT and not info.value.stopped
    else:  # the real XArmAPI, and no controller listening on this machine
        with pytest.raises(ArmFault, match="cannot connect to the xArm at 127.0.0.1") as info:
            XArmDriver.open("127.0.0.1", cal)
        assert not info.value.stopped

    def unreachable(host, **kw):
        raise Exception("connect socket failed")  # what XArmAPI raises when the socket does not open

    with pytest.raises(ArmFault, match="cannot connect to the xArm at 192.0.2.1: connect socket failed"):
        XArmDriver.open("192.0.2.1", cal, api_factory=unreachable)
    opened = XArmDriver.open("fake", cal, api_factory=lambda host, **kw: FakeXArm(host, calibration=cal, **kw))
    assert opened.api.state == 0 and opened.api.connected
    opened.close()
    assert not opened.api.connected


def test_an_sdk_exception_while_preparing_stops_the_arm(cal):
    fake = FakeXArm("fake", calibration=cal, raise_on=("set_mode", 1))
    with pytest.raises(ArmFault, match="preparing the arm, the SDK raised ConnectionResetError") as info:
        XArmDriver(fake, cal).prepare()
    assert info.value.stopped and _methods(fake)[-1] == "emergency_stop"
    assert "connection is down" in info.value.reason  # the fake's socket went with the exception
