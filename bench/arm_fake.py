"""Every command of the grammar planned, checked and carried out on the fake xArm (and, with --sim, in the sim).

    python bench/arm_fake.py [--calibration cell.json] [--seed 0] [--sim]

For each distinct command of the NAVIR grammar (47: every verb, object, container and
pose): the plan in the calibrated simulated cell (:class:`agents.arm.plan.Planner`),
its checks (:func:`agents.arm.safety.check_plan`), then :class:`agents.arm.xarm.XArmDriver`
sending it to a fresh :class:`agents.arm.fake.FakeXArm` standing at ``home`` (the fake
enforces the workspace box, the joint ranges and the speed limits itself). With ``--sim``
each plan is also played in ``NavirCell-v0`` (:class:`agents.arm.simarm.SimArm`) and
judged by the task's success check. Then the refusal: the same cell with the workspace
box cut short of the green cube, and ``pick up the green cube`` must be refused before
any call moves the fake.

Prints JSON: per verb, commands planned / passed the checks / executed with 0 violations
(/ succeeded in the sim), the fake's limit violations and SDK calls, the fastest joint any
plan needs, the worst distance between a target and where the simulated TCP settled, the
refusal's violation, and timings.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calibration", default=None, help="a calibration file (default: the simulated cell's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sim", action="store_true", help="also play every plan in NavirCell-v0")
    args = p.parse_args(argv)

    from agents.arm.calibration import Calibration, cell_calibration, load_calibration
    from agents.arm.fake import FakeXArm
    from agents.arm.plan import PlanError, Planner
    from agents.arm.safety import check_plan
    from agents.arm.simarm import SimArm
    from agents.arm.xarm import ArmFault, XArmDriver
    from navir_avsr.lang.grammar import COMMANDS, VERBS, Command

    cal = load_calibration(args.calibration) if args.calibration else cell_calibration()
    per_verb = {v: {"commands": 0, "planned": 0, "checked": 0, "executed": 0, "violations": 0, "sim_success": 0}
                for v in VERBS}
    problems: list[dict] = []
    calls = fastest = worst = 0.0
    t0 = time.perf_counter()
    sim = SimArm(cal) if args.sim else None
    with Planner(cal, seed=args.seed) as planner:
        for c in COMMANDS:
            row = per_verb[c.verb]
            row["commands"] += 1
            try:
                plan = planner.plan(c)
            except PlanError as exc:
                problems.append({"command": c.to_dict(), "problem": str(exc)})
                continue
            row["planned"] += 1
            check = check_plan(plan, cal)
            fastest = max(fastest, check.max_joint_speed)
            if not check.ok:
                problems.append({"command": c.to_dict(), "problem": [v.to_dict() for v in check.violations]})
                continue
            row["checked"] += 1
            fake = FakeXArm("fake", calibration=cal)
            driver = XArmDriver(fake, cal)
            try:
                driver.prepare()
                driver.execute(plan)
                row["executed"] += 1
            except ArmFault as exc:
                problems.append({"command": c.to_dict(), "problem": exc.reason})
            row["violations"] += len(fake.violations)
            calls += len(fake.calls)
            if sim is not None:
                played = sim.execute(plan)
                row["sim_success"] += int(played["success"])
                worst = max(worst, played["max_error_mm"])
                if not played["success"]:
                    problems.append({"command": c.to_dict(), "problem": f"sim: {played['reason']}"})
        wall = time.perf_counter() - t0

        d = cal.to_dict()
        x, y, _ = cal.objects["green_cube"]
        d["workspace"]["upper"][1] = y - 10.0
        tight = Calibration.from_dict(d)
        fake = FakeXArm("fake", calibration=tight)
        driver = XArmDriver(fake, tight)
        driver.prepare()
        refusal: dict = {"command": "pick up the green cube", "workspace_upper_y": y - 10.0}
        with Planner(tight, seed=args.seed) as tight_planner:
            plan = tight_planner.plan(Command("pick", "green_cube"))
        check = check_plan(plan, tight)
        refusal["refused"] = not check.ok
        refusal["first_violation"] = check.violations[0].to_dict() if check.violations else None
        try:
            driver.execute(plan)
        except ValueError as exc:  # UnsafePlanError: nothing of the plan is sent
            refusal["driver"] = str(exc)
        refusal["motions_sent"] = len(fake.motions())
    if sim is not None:
        sim.close()

    total = {k: sum(r[k] for r in per_verb.values()) for k in next(iter(per_verb.values()))}
    if sim is None:
        for r in (*per_verb.values(), total):
            del r["sim_success"]
    out = {"bench": "every grammar command on xarm:fake" + (" and in the sim" if sim else ""),
           "calibration": cal.name, "seed": args.seed, "per_verb": per_verb, "total": total,
           "fake_calls": int(calls), "max_joint_speed_rad_s": round(fastest, 3),
           "max_settle_error_mm": round(worst, 2) if sim else None, "problems": problems,
           "out_of_workspace": refusal, "wall_s": round(wall, 1)}
    print(json.dumps(out, indent=2))
    ok = not problems and total["violations"] == 0 and refusal["refused"] and refusal["motions_sent"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
