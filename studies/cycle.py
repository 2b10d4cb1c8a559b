"""The whole insertion cycle under the compliant contact: strategies side by side.

    python -m studies.cycle [--chamfer 45] [--start-height 0.025] [--task FILE] [--robot FILE]

From rest at the start height above first contact (task file, `approach.height_m`) through
the chamfer and down the hole to the insertion depth (`hole.insertion_depth_m`), within the z
axis's speed and acceleration limits (robot file), every misalignment case driven through the
compliant contact of the whole hole (`models.contact`):

  constant speed       one speed for the approach and the crossing, the largest at which
                       every case's contact load stays within the allowable one
  paper, as published  full-speed approach, stop at first contact, the min-curve
  paper, made safe     the same with the crossing's speed capped at the largest safe value
  rigid optimum        the same with the optimum of the rigid problem (`studies.min_time`),
                       uncapped: what the rigid plan does to the parts
  contact optimum      the contact-consistent minimum-time cycle
                       (`ocp.contact_plan.contact_optimum`), started from the paper's
                       strategy made safe; never worse than it

The searches and the optimiser simulate with the compiled fixed-step simulator
(`models.contact_stepper`); every strategy reported is judged by one safety rule on the exact
simulation (`ocp.contact_plan.safety`: CVODES, nonlinear robot, loads read every 2 µs, a
settle horizon of two slowest periods and the energy bound after it). Writes summary.yaml,
strategies.csv, cycle_profiles.csv and two figures. Exit status: 0 done, 2 bad input,
3 infeasible.
"""

from __future__ import annotations

import argparse
import time

import yaml

from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.contact_plan.comparison import compare_strategies
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.robustness import REFINE_EVALUATIONS, ContactChecker, search_contact
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.problem.uncertainty import UncertaintySet
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.min_time import rigid_optimum
from studies._cli import (
    Progress,
    check_arguments,
    common_arguments,
    run,
    staged_output,
    task_arguments,
)
from studies._reports import cycle_figures, drawn_aside, print_cycle_table, write_cycle_outputs


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.cycle", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/cycle")
    task_arguments(parser)
    parser.add_argument("--start-height", type=float, default=None,
                        help="start height above first contact, m (default: the task's)")
    parser.add_argument("--robust", action="store_true",
                        help="also search the misalignment box for each safe strategy "
                             "(python -m studies.robustness; a minute or two each)")
    args = parser.parse_args(argv)
    check_arguments(args)
    return args


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = arguments(argv)
    say = Progress(args.quiet)
    overrides = {} if args.start_height is None else {"approach.height_m": args.start_height}
    task = load_task(args.task, chamfer_deg=args.chamfer, signs=args.signs, **overrides)
    robot_path = args.robot or DEFAULT_ROBOT
    model = ScaraModel(load_robot(robot_path))
    cases = build_cases(task)
    dt = args.dt_us / 1e6          # its range checked with the arguments

    say(f"baseline: {len(cases)} cases (the rigid optimum is solved beside the first searches)")
    b = plan_baseline(model, cases, dt_export=dt)
    comparison = compare_strategies(
        InsertionTask.of(model, task, cases), b,
        lambda: rigid_optimum(model, cases, b, dt_export=dt),
        say, reference=False)
    # the figures drawn while each case's own optimum is solved: its last cases leave a core
    with drawn_aside(cycle_figures(comparison)) as figures_into:
        comparison.add_references(say)
        summary = {"H_m": float(b.H), "T_min_rigid_s": float(b.min_curve.crossing),
                   **comparison.summary, "task": task.raw, "robot": str(robot_path)}
        if args.robust:   # the constant speed, the paper's made safe, the contact optimum
            space = UncertaintySet(task, model.robot)
            say(f"the uncertainty set ({space.describe()}): 256 Sobol points and climbs per "
                "safe strategy")
            summary["robustness"] = {s.name: search_contact(
                ContactChecker(comparison.task, space, s), space, s.name,
                evaluations=REFINE_EVALUATIONS + 10 * len(space.numbers)).summary()
                for s in [comparison.strategies[k] for k in (0, 2, 4)]}
        with staged_output(args.out) as out:
            (out / "summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False,
                                                             allow_unicode=True))
            written = ["summary.yaml", *write_cycle_outputs(out, comparison, figures=False),
                       *figures_into(out)]
    if not args.quiet:
        print_cycle_table(comparison.summary)
        print(f"wrote {', '.join(written)} to {args.out} ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
