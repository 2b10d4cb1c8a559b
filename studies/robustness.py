"""Safe for every misalignment, not only the eight cases.

    python -m studies.robustness [--plan paper-safe] [--samples 256] [--seed 0] [--out DIR]

For the task's misalignment box (|dx|, |dy| ≤ d, |dθz| ≤ dθ, every sign; task file
`misalignment:`):

  rigid claim    the min-curve of the task's cases against the box under the paper's
                 virtual loads (the crossing rule on each point's step response), in the
                 paper's sign orthant and with every sign: "the eight cases bound every
                 misalignment", its verdict and the worst counter-example
  rigid exchange the rigid plan (the min-curve) re-planned with the worst point added as a
                 case, until none is left (--rigid-rounds)
  contact search the chosen plan (--plan: the paper's strategy made safe, the largest safe
                 constant speed, or the contact-consistent optimum) against the box in the
                 compliant contact: Sobol samples through the compiled stepper, Nelder–Mead
                 from the worst few, the worst point through the exact simulation
  contact exchange  the same planner (for the contact optimum: its whole multi-start solve,
                 minutes a round) re-planned with the worst point added as a case
                 (--exchange-rounds; 0: none)

Writes summary.yaml, samples.csv (every sample's peak per load, later bound, ratio),
fig_peak_map.png (the ratio over (dx, dy) in three slabs of dθz, the task's cases marked) and
fig_peak_histogram.png. Exit status: 0 done, 2 bad input, 3 infeasible.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import yaml

from models.contact_stepper import ContactStepper
from models.errors import InputError
from models.processes import Forked
from models.scara import ScaraModel
from ocp.contact_plan.contact_optimum import contact_optimum
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.robustness import (
    REFINE_EVALUATIONS,
    REFINE_STARTS,
    ContactChecker,
    ContactSearch,
    robust_strategy,
    search_contact,
)
from ocp.contact_plan.strategies import largest_safe_cap, largest_safe_speed
from ocp.problem.misalignments import SAMPLES, SEED, MisalignmentBox, signed
from ocp.problem.task import Task
from ocp.problem.uncertainty import UncertaintySet
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.robustness import rigid_claim, robust_rigid_plan
from studies._cli import Progress, common_arguments, run, staged_output, task_arguments, task_inputs
from studies._reports import plot_histogram, plot_map, write_samples

PLANS = ("paper-safe", "constant", "contact-optimum")


# The paper's strategy made safe reaches a plan the search finds safe over the default box
# after eight plans (seven points added); the contact optimum had not after four.
EXCHANGE_ROUNDS, EXCHANGE_ROUNDS_OPTIMUM = 8, 3


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.robustness", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/robustness")
    task_arguments(parser)
    parser.add_argument("--plan", choices=PLANS, default="paper-safe",
                        help="the strategy searched in the contact (default: paper-safe)")
    parser.add_argument("--samples", type=int, default=SAMPLES,
                        help=f"Sobol points of the set (default {SAMPLES})")
    parser.add_argument("--nominal", action="store_true",
                        help="the misalignment box alone, every other number at its nominal "
                             "value (by default the box × every range the task and robot "
                             "files state)")
    parser.add_argument("--seed", type=int, default=SEED, help="the Sobol scrambling's seed")
    parser.add_argument("--starts", type=int, default=REFINE_STARTS,
                        help="local climbs from the worst samples")
    parser.add_argument("--rigid-rounds", type=int, default=4,
                        help="plans of the rigid exchange at most (0: none)")
    parser.add_argument("--exchange-rounds", type=int, default=None,
                        help="plans of the contact exchange at most (0: none; default "
                             f"{EXCHANGE_ROUNDS} for the heuristics, whose rounds take seconds, "
                             f"{EXCHANGE_ROUNDS_OPTIMUM} for the contact optimum, minutes a "
                             "round)")
    parser.add_argument("--add", type=int, default=1,
                        help="points over the allowable added as cases per exchange round "
                             "(default 1: the worst; more cover several exposed regions)")
    parser.add_argument("--no-figures", action="store_true")
    args = parser.parse_args(argv)
    if args.exchange_rounds is None:
        args.exchange_rounds = (EXCHANGE_ROUNDS_OPTIMUM if args.plan == "contact-optimum"
                                else EXCHANGE_ROUNDS)
    if not 1 <= args.add <= 26:
        raise InputError(f"--add: must be between 1 and 26, got {args.add}")
    for name in ("samples", "starts", "rigid_rounds", "exchange_rounds"):
        value = getattr(args, name)
        if value < (1 if name == "samples" else 0):
            raise InputError(f"--{name.replace('_', '-')}: must be "
                             f"{'at least 1' if name == 'samples' else 'non-negative'}, "
                             f"got {value}")
    return args


def rigid_part(model: ScaraModel, task: Task, cases: list, samples: int, seed: int,
               rounds: int) -> dict:
    """The rigid claim over the box (the paper's signs, every sign) and, with `rounds`, the
    rigid exchange: one core's work, run beside the contact part; quiet (its numbers are
    in the summary and the report)."""
    claims = {}
    for positive in (True, False):
        row, search = rigid_claim(model, task, cases, MisalignmentBox.of(task, positive),
                                  samples, seed)
        claims["paper_signs" if positive else "every_sign"] = {**row, **search.summary()}
    sections: dict = {"rigid_claim": claims}
    if rounds:
        sections["rigid_exchange"] = {
            key: robust_rigid_plan(model, task, cases, MisalignmentBox.of(task, positive),
                                   rounds, samples, seed).summary()
            for key, positive in (("paper_signs", True), ("every_sign", False))}
    return sections


def contact_part(model: ScaraModel, task: Task, cases: list, space: UncertaintySet,
                 args: argparse.Namespace, say: Progress) -> tuple[dict, ContactSearch]:
    """The chosen plan, its search through the contact and, with --exchange-rounds, its
    exchange: the summary's sections and the search."""
    b = plan_baseline(model, cases)
    insertion = InsertionTask.of(model, task, cases)
    stepper = ContactStepper(model, cases, insertion.law, insertion.limits)

    def paper_safe(it: InsertionTask, st: ContactStepper):
        return largest_safe_cap(it, b.min_curve, b.H, stepper=st)[0]

    def constant(it: InsertionTask, st: ContactStepper):
        return largest_safe_speed(it, stepper=st)

    def optimum(it: InsertionTask, st: ContactStepper):
        return contact_optimum(it, paper_safe(it, st), [constant(it, st)], reference=False,
                               say=say).strategy

    planner = {"paper-safe": paper_safe, "constant": constant, "contact-optimum": optimum}[
        args.plan]
    say(f"plan: {args.plan}")
    strategy = planner(insertion, stepper)
    say(f"contact search: {args.samples} points of the set ({space.describe()}) through the "
        f"stepper, {args.starts} climbs, the worst through the exact simulation")
    t0 = time.perf_counter()
    found = search_contact(ContactChecker(insertion, space, strategy), space, strategy.name,
                           args.samples, args.seed, args.starts,
                           evaluations=REFINE_EVALUATIONS + 10 * len(space.numbers))
    sections: dict = {"contact_search": {**found.summary(), "cycle_s": float(strategy.cycle_s),
                                         "search_s": time.perf_counter() - t0}}
    if args.exchange_rounds:
        say("contact exchange: the plan re-planned with the worst point added")
        sections["contact_exchange"] = robust_strategy(
            model, task, cases, planner, space, args.exchange_rounds, args.samples, args.seed,
            args.starts, say=say, first=(strategy, found), added=args.add).summary()
    return sections, found


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = arguments(argv)
    say = Progress(args.quiet)
    task, model, cases = task_inputs(args)
    space = (UncertaintySet.nominal if args.nominal else UncertaintySet)(task, model.robot)
    box = space.box
    summary: dict = {"box": {"d_m": box.d, "dtheta_rad": box.dtheta, "samples": args.samples,
                             "seed": args.seed}, "over": space.describe(),
                     "ranges": space.summary()}

    say("rigid claim and rigid exchange: the min-curve against the box (the paper's signs, "
        "every sign), in another process beside the contact part")
    with Forked(rigid_part, model, task, cases, args.samples, args.seed,
                args.rigid_rounds) as rigid:
        contact, found = contact_part(model, task, cases, space, args, say)
        summary.update({**rigid.result(), **contact})
    summary["task"] = task.raw
    summary["wall_time_s"] = time.perf_counter() - start

    with staged_output(args.out) as out:
        (out / "summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False,
                                                         allow_unicode=True))
        write_samples(out / "samples.csv", found)
        written = ["summary.yaml", "samples.csv"]
        if not args.no_figures:
            marks = np.array([signed(c) for c in cases])
            plot_map(out / "fig_peak_map.png", found, space, marks, [c.name for c in cases])
            plot_histogram(out / "fig_peak_histogram.png", found)
            written += ["fig_peak_map.png", "fig_peak_histogram.png"]
    if not args.quiet:
        report(summary, found)
        print(f"wrote {', '.join(written)} to {args.out} ({time.perf_counter() - start:.1f} s)")
    return 0


def report(summary: dict, found: ContactSearch) -> None:
    for row in summary["rigid_claim"].values():
        print(f"{row['claim']} | {row['model']} | {row['verdict']}")
    for key, ex in summary.get("rigid_exchange", {}).items():
        print(f"rigid exchange ({key}): {len(ex['rounds'])} plans, added {ex['added'] or 'none'}; "
              f"crossing {ex['T_plan_eight_s'] * 1e3:.4f} → {ex['T_plan_robust_s'] * 1e3:.4f} ms "
              f"({ex['cost']:+.2%}); {ex['reason']}")
    s = summary["contact_search"]
    w = s["worst"]
    exact = w["exact"] or {}
    print(f"contact search, {s['plan']}: {s['exceed']} of {s['samples']} samples exceed the "
          f"allowable; worst (dx, dy, dθz) = ({w['dx_m'] * 1e6:.2f} µm, {w['dy_m'] * 1e6:.2f} µm, "
          f"{w['dtheta_rad'] * 1e3:.4f} mrad): ratio {w['ratio']:.3f} (simulated "
          f"{w['simulated_peak_ratio']:.3f}, later bound {w['later_bound_ratio']:.3f}); exact: "
          f"{exact.get('status')} {exact.get('peak_ratio', float('nan')):.3f} "
          f"({exact.get('peak_load')})")
    print("  peak per load: " + ", ".join(f"{k} {v:.3f}" for k, v in w["peak_per_load"].items()))
    print("  the task's cases (ratio, percentile among the samples): " + ", ".join(
        f"{n} {c['ratio']:.3f} ({c['percentile']:.0f} %)" for n, c in s["cases"].items()))
    ex = summary.get("contact_exchange")
    if ex:
        print(f"contact exchange: {len(ex['rounds'])} plans, added {ex['added'] or 'none'}; cycle "
              f"{ex['cycle_eight_s'] * 1e3:.3f} → {ex['cycle_robust_s'] * 1e3:.3f} ms "
              f"({ex['cost']:+.2%}); {ex['reason']}; final plan on its cases: "
              f"{ex['final_verdict_on_its_cases']}")


if __name__ == "__main__":
    raise SystemExit(run(main))
