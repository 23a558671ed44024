"""The arm side of the live loop: decoded commands carried out on the simulated cell or a real xArm 6.

One module per job, in the order a command goes through them (``navir run``,
:mod:`agents.cli.arm_run`, drives them; docs/arm.md is the guide for a real cell):

- :mod:`~agents.arm.heard`: the commands, as an iterable of :class:`~agents.arm.heard.Heard`
  (typed sentences, decoded clips, a live front end);
- :mod:`~agents.arm.calibration`: the cell calibration file (where things stand, the
  poses, the limits) and its frames;
- :mod:`~agents.arm.plan`: the scripted expert's plan, made in the simulated cell laid
  out from the calibration, as Cartesian moves and gripper commands (``MotionPlan``);
- :mod:`~agents.arm.safety`: every target checked against the workspace box, the joint
  limits and the speed limits;
- :mod:`~agents.arm.session`: the loop (refusals, confirmation of unreliable decodes,
  what the cell has become);
- the arms: :mod:`~agents.arm.simarm` (``NavirCell-v0``), :mod:`~agents.arm.xarm` (a real
  xArm 6 through ``xarm-python-sdk``, the optional extra ``xarm``) and
  :mod:`~agents.arm.fake` (a stand-in with the SDK's names that records and enforces);
  :mod:`~agents.arm.sdk` holds what navir takes from the SDK (units, ranges, codes).

Nothing here imports the SDK, torch or MuJoCo at import time.
"""
