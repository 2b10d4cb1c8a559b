"""The fastest insertion through the chamfer over all misalignment cases at once (SPEC §5–6).

    python -m studies.min_time --chamfer 45 [--task FILE] [--robot FILE] [-N 100]
                               [--signs all] [--dynamics linearised|nonlinear] [--out DIR]
                               [--servo-hz HZ] [--cases-only | --nominal] [--no-recommended]
                               [--no-figures] [--no-contact]

Plans the paper's baseline (step responses, min-curve, constant speed), solves the
minimum-time optimal control problem from it with IPOPT, verifies every reported profile by
re-simulating all cases with an independent integrator (DOP853) on a grid 10x finer than the
samples, validates every profile under the compliant contact, prints the comparison and
writes summary.yaml, profiles.csv, loads.csv and two figures (--no-figures: not the
figures; --no-contact: without the contact validation). Then the recommended plan: the
fastest insertion the safety rule verifies in the task's cases, searched over the whole
misalignment box and slowed until the search finds nothing over the allowable
(recommended.csv, box_samples.csv, fig_box_peaks.png; --cases-only: verified in the task's
cases alone). Exit status: 0 done, 2 bad input, 3 infeasible.
"""

from __future__ import annotations

import argparse
import csv
import platform
import time
from contextlib import AbstractContextManager, nullcontext
from dataclasses import replace
from importlib.metadata import version
from pathlib import Path
from typing import TYPE_CHECKING

import casadi
import numpy as np
import scipy
import yaml

from models.errors import InfeasibleError, InputError
from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.problem.cases import Case, build_cases
from ocp.problem.task import MAX_APPROACH_M, Task, load_task
from ocp.rigid_plan.baseline import Baseline, SampledProfile, plan_baseline
from ocp.rigid_plan.min_time import MinTimeResult, rigid_optimum
from ocp.rigid_plan.verification import Verification, verify
from studies._cli import (
    MAX_SERVO_HZ,
    Progress,
    check_arguments,
    check_range,
    common_arguments,
    run,
    staged_output,
    task_arguments,
)
from studies._reports import (
    drawn_aside,
    plot_allowable,
    plot_map,
    print_cycle_table,
    pyplot,
    write_cycle_outputs,
    write_samples,
)

if TYPE_CHECKING:
    from ocp.contact_plan.insertion import InsertionTask
    from ocp.contact_plan.validation import ContactValidation


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.min_time", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/min_time")
    task_arguments(parser)
    parser.add_argument("-N", type=int, default=100, help="collocation intervals (default 100)")
    parser.add_argument("--dynamics", choices=("nonlinear", "linearised"), default="nonlinear",
                        help="robot model inside the optimiser (default nonlinear; linearised "
                             "solves 1.7x faster, T* within 5e-6; profiles are always built and "
                             "verified with the nonlinear model)")
    parser.add_argument("--start-height", type=float, default=None,
                        help="also plan the whole cycle from this height above first contact, "
                             "m: the strategies under the compliant contact side by side, as "
                             "python -m studies.cycle (about 45 s more), in summary.yaml's "
                             "`cycle` section")
    parser.add_argument("--no-figures", action="store_true",
                        help="write no figures (the numbers and tables are the same)")
    parser.add_argument("--no-contact", action="store_true",
                        help="leave out everything under the compliant contact: the validation "
                             "of the rigid profiles and the recommended plan")
    parser.add_argument("--no-recommended", action="store_true",
                        help="leave out the recommended plan (the fastest insertion the safety "
                             "rule verifies under the compliant contact)")
    parser.add_argument("--servo-hz", type=float, default=None,
                        help="resample the recommended plan at this servo rate (verified again "
                             "as sampled); default: 10 kHz samples")
    parser.add_argument("--reference", action="store_true",
                        help="beside the recommended plan, each case's own contact-consistent "
                             "optimum and the ratio of the plan's cycle to the slowest "
                             "(half a minute more; python -m studies.cycle always reports it)")
    parser.add_argument("--cases-only", action="store_true",
                        help="hand out the fastest plan verified on the task's cases alone, at "
                             "the nominal values, without searching the uncertainty set (by "
                             "default the plan handed out is safe over the set: the "
                             "misalignment box and every range the task and robot files state, "
                             "searched by 256 Sobol points over every dimension, local "
                             "climbs and each case's worst vertex of the ranges, and where the "
                             "plan of the task's cases overloads a point "
                             "of it, the robust optimum: the contact-consistent optimum over "
                             "scenarios of the set, by an exchange; summary.yaml's "
                             "`recommended.robustness` and `.exchange`)")
    parser.add_argument("--nominal", action="store_true",
                        help="plan at the nominal values alone: the plan handed out is safe "
                             "over the misalignment box, every other number at its nominal "
                             "value (the ranges the files state are left out)")
    args = parser.parse_args(argv)
    check_arguments(args)
    if args.nominal and (args.cases_only or args.no_contact or args.no_recommended):
        raise InputError("--nominal: not with --cases-only, --no-contact or --no-recommended "
                         "(each leaves out the search of the plan handed out)")
    if args.cases_only and (args.no_contact or args.no_recommended):
        raise InputError("--cases-only: concerns the recommended plan; drop "
                         "--no-contact and --no-recommended")
    if args.servo_hz is not None:
        check_range(args.servo_hz, "--servo-hz", 0.0, MAX_SERVO_HZ, "Hz", low_open=True)
    if args.start_height is not None and args.no_contact:
        raise InputError("--start-height: the cycle is planned under the compliant contact; "
                         "drop --no-contact")
    if args.start_height is not None:
        check_range(args.start_height, "--start-height", 0.0, MAX_APPROACH_M, "m", low_open=True)
    return args


def baseline_of(model: ScaraModel, task: Task, cases: list[Case], dt_export: float,
                say: Progress) -> Baseline:
    """The paper's baseline: step responses, min-curve, constant speed."""
    limits = (model.robot.v_max, model.robot.a_max) if task.z_axis_limits else (np.inf, np.inf)
    say(f"baseline: step responses of {len(cases)} cases at chamfer "
        f"{np.degrees(task.chamfer):g} deg" + (", z-axis limits on" if task.z_axis_limits else ""))
    return plan_baseline(model, cases, dt_export=dt_export, v_max=limits[0], a_max=limits[1])


def solve(model: ScaraModel, cases: list[Case], baseline: Baseline, N: int, linear: bool,
          dt_export: float, say: Progress) -> tuple[MinTimeResult, dict[str, Verification]]:
    """The optimum from the baseline and the verification of every profile reported."""
    result = rigid_optimum(model, cases, baseline, N, linear, dt_export, say)
    say("verification: every profile re-simulated with DOP853 on a 10x finer grid")
    profiles = reported_profiles(baseline, result)
    cache: dict = {}
    checks = {p.name: verify(model, cases, p, cache=cache) for p in profiles}
    return result, checks


def reported_profiles(b: Baseline, r: MinTimeResult) -> list[SampledProfile]:
    """The profiles the command reports: min-curve, (limited baseline,) constant speed,
    optimal."""
    profiles = [b.min_curve, b.constant_speed, r.profile]
    if b.reference is not b.min_curve:
        profiles.insert(1, b.reference)
    return profiles


def insertion_task(model: ScaraModel, task: Task, cases: list[Case]) -> InsertionTask:
    """The task under the compliant contact, shared by the validation and the plans in it."""
    # imported here: the contact model is a second simulator that --no-contact never loads
    from ocp.contact_plan.insertion import InsertionTask

    return InsertionTask.of(model, task, cases)


def validate(insertion: InsertionTask, task: Task, profiles: list[SampledProfile],
             say: Progress) -> dict[str, ContactValidation]:
    """Every reported profile under the compliant contact, judged by the safety rule."""
    from ocp.contact_plan.validation import simulate_together, validate_in_contact

    say(f"contact validation: every profile through the whole hole "
        f"(k_c = {insertion.law.stiffness:.3g} N/m, clearance {task.clearance * 1e6:g} µm), "
        "judged by the safety rule")
    simulate_together(insertion, profiles)
    return {p.name: validate_in_contact(insertion, p) for p in profiles}


def task_summary(task: Task, robot_path: Path, cases: list[Case]) -> dict:
    """What summary.yaml says of the inputs: the chamfer, every input used, and per case its
    misalignment, its loads and its depth."""
    return {
        "chamfer_deg": float(np.degrees(task.chamfer)),
        "task": task.raw,
        "robot": str(robot_path),
        "cases": {c.name: {
            "label": c.label,
            "misalignment": {"dx_m": float(c.misalignment[0]), "dy_m": float(c.misalignment[1]),
                             "dtheta_rad": float(c.misalignment[2])},
            "loads": {"Fx_N": float(c.load_step[0]), "Fy_N": float(c.load_step[1]),
                      "tau_z_Nm": float(c.load_step[2])},
            "depth_m": float(c.depth)} for c in cases}}


def software() -> dict:
    return {"python": platform.python_version(), "casadi": casadi.__version__,
            "numpy": np.__version__, "scipy": scipy.__version__,
            "matplotlib": version("matplotlib"), "pyyaml": yaml.__version__}


def summary(task: Task, robot_path: Path, cases: list[Case], b: Baseline, r: MinTimeResult,
            checks: dict[str, Verification], contact: dict[str, ContactValidation], N: int,
            dynamics: str) -> dict:
    def f(x: float) -> float:
        return float(x)

    ref = b.reference
    opt = checks["optimal"]
    out = task_summary(task, robot_path, cases)
    for i, c in enumerate(cases):
        out["cases"][c.name].update({
            "step_crossing_s": f(b.step_crossing[i]),
            "overshoot_m": {k: f(v) for k, v in
                            b.responses[i].overshoot(b.curve.crossings[i]).items()},
            "optimal_violation_m": f(opt.violation[i])})
    out.update({
        "worst_case": cases[b.worst].name,
        "H_m": f(b.H),
        "min_curve": {"crossing_s": f(b.min_curve.crossing),
                      "max_violation_m": checks["min_curve"].max_violation},
        "constant_speed": {"speed_m_s": f(b.H / ref.crossing), "crossing_s": f(ref.crossing),
                           "max_violation_m": checks["constant_speed"].max_violation},
        "optimal": {
            "crossing_s": f(r.crossing),
            "nlp_crossing_s": f(r.T_nlp),
            "gain_vs_baseline": f(1.0 - r.crossing / ref.crossing),
            "iterations": r.solution.iterations,
            "build_s": f(r.build_s),
            "solve_s": f(r.solution.solve_s),
            "status": r.status,
            "fallback": r.fallback,
            "baseline_certified_optimal": r.certified,
            "nlp_cases": list(r.nlp_cases),
            "certified_by": ("" if not r.certified else "all cases"
                             if len(r.nlp_cases) == len(cases) else
                             f"case {r.nlp_cases[0]} alone, a relaxation of the "
                             f"{len(cases)} cases"),
            "max_violation_m": opt.max_violation,
            "max_load_violation": opt.max_load_violation,
            "verification_grid_points": opt.grid_points,
            "intervals": N,
            "dynamics": dynamics,
        },
        "z_axis_limits": {"applied": task.z_axis_limits,
                          "v_max_m_s": f(b.limits[0]) if task.z_axis_limits else None,
                          "a_max_m_s2": f(b.limits[1]) if task.z_axis_limits else None},
        "software": software(),
    })
    if b.reference is not b.min_curve:
        out["limited_min_curve"] = {"crossing_s": f(ref.crossing),
                                    "max_violation_m": checks[ref.name].max_violation}
    if not contact:
        return out
    out["contact_validation"] = {
        "stiffness_N_m": f(task.contact_stiffness), "damping_s_m": f(task.contact_damping),
        "friction": f(task.mu), "clearance_m": f(task.clearance),
        "insertion_depth_m": f(task.insertion_depth),
        **{name: {"verdict": v.verdict.status, "safe": v.safe,
                  "finding": v.finding(name != "constant_speed"),
                  "horizon_s": f(v.verdict.horizon), "cases": v.per_case()}
           for name, v in contact.items()}}
    return out


def write_profiles(path: Path, profiles: list[SampledProfile]) -> None:
    """All profiles on the union of their sample grids (each is linear between its samples,
    so reading it there loses nothing)."""
    t = np.unique(np.concatenate([p.t for p in profiles]))
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", *[f"z_{p.name}_m" for p in profiles]])
        columns = [np.interp(t, p.t, p.z) for p in profiles]
        for k, tk in enumerate(t):
            writer.writerow([f"{tk:.9g}", *[f"{col[k]:.9g}" for col in columns]])


def write_loads(path: Path, cases: list[Case], profile: SampledProfile) -> None:
    """Each case's loads piece by piece (a row at every change, and one at the crossing)."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", "case", "Fx_N", "Fy_N", "tau_z_Nm"])
        for c, loads in zip(cases, profile.loads):
            starts = loads.t[:len(loads.w)]
            for tk, w in zip(starts[starts < profile.crossing], loads.w):
                writer.writerow([f"{tk:.9g}", c.name, *[f"{v:.9g}" for v in w]])
            writer.writerow([f"{profile.crossing:.9g}", c.name,
                             *[f"{v:.9g}" for v in loads.at(profile.crossing)]])


def plot_loads(path: Path, cases: list[Case], profile: SampledProfile) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    names = ("Fx [N]", "Fy [N]", "τz [N m]")
    t = np.linspace(0.0, profile.crossing, 2001)
    for c, loads in zip(cases, profile.loads):
        w = loads.at(t)
        for j, ax in enumerate(axes):
            if c.acting[j]:
                ax.step(t * 1e3, w[:, j], where="post", label=c.name, lw=1.0)
    for j, ax in enumerate(axes):
        ax.set_ylabel(names[j])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="lower right")
    axes[-1].set_xlabel("t [ms]")
    axes[0].set_title("Optimal contact loads per case, in {H} (bounded by the allowable loads)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_table(cases: list[Case], b: Baseline, r: MinTimeResult,
                checks: dict[str, Verification], contact: dict[str, ContactValidation], N: int,
                dynamics: str, out: Path, files: list[str], elapsed: float) -> None:
    opt = checks["optimal"]
    print(f"{'case':<6} {'label':<20} {'depth µm':>9} {'t_i ms':>10} {'τ_i opt ms':>11} "
          f"{'viol opt m':>11}")
    for i, c in enumerate(cases):
        print(f"{c.name:<6} {c.label:<20} {c.depth * 1e6:9.4f} {b.step_crossing[i] * 1e3:10.6f} "
              f"{opt.crossing[i] * 1e3:11.6f} {opt.violation[i]:11.3e}")
    ref = b.reference
    print(f"worst case: {cases[b.worst].name} ({cases[b.worst].label}); H = {b.H * 1e6:.4f} µm")
    print(f"{'profile':<22} {'crossing ms':>12} {'vs baseline':>12} {'max violation m':>16}")
    rows = [(b.min_curve.name, b.min_curve.crossing)]
    if ref is not b.min_curve:
        rows.append((ref.name, ref.crossing))
    rows += [("constant_speed", ref.crossing), ("optimal", r.crossing)]
    for name, T in rows:
        print(f"{name:<22} {T * 1e3:12.6f} {T / ref.crossing - 1:+12.2e} "
              f"{checks[name].max_violation:16.3e}")
    print(f"constant speed {b.H / ref.crossing * 1e3:.3f} mm/s")
    relaxed = len(r.nlp_cases) < len(cases)
    nlp = (f"case {r.nlp_cases[0]} alone (a relaxation: it drops the other cases' constraints, "
           f"so its T bounds every case's from below)" if relaxed else f"{len(cases)} cases")
    print(f"optimal: IPOPT on {nlp}: {r.solution.status}, {r.solution.iterations} iterations, "
          f"build {r.build_s:.2f} s, solve {r.solution.solve_s:.2f} s, N = {N}, {dynamics} "
          f"robot; NLP T = {r.T_nlp * 1e3:.6f} ms ({r.T_nlp / ref.crossing - 1:+.2e})")
    print(f"optimal: {r.status}; gain {1 - r.crossing / ref.crossing:.2e}; load-bound "
          f"violation {opt.max_load_violation:.1e}; fallback {'yes' if r.fallback else 'no'}")
    if contact:
        print("peak contact load / allowable, per case (compliant contact; > 1 is an overload)")
        names = [r.case.name for r in next(iter(contact.values())).responses]
        print(f"{'profile':<22} " + " ".join(f"{n[:6]:>6}" for n in names))
        for name, v in contact.items():
            print(f"{name:<22} " + " ".join(f"{x:6.2f}" for x in v.peak_ratio))
        for name, v in contact.items():
            print(v.finding(name != "constant_speed"))
    print(f"wrote {', '.join(files)} to {out} ({elapsed:.1f} s)")


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = arguments(argv)
    say = Progress(args.quiet)
    task = load_task(args.task, chamfer_deg=args.chamfer, signs=args.signs)
    robot_path = args.robot or DEFAULT_ROBOT
    model = ScaraModel(load_robot(robot_path))
    cases = build_cases(task)
    contact = not args.no_contact
    planned = contact and not args.no_recommended
    insertion = None if not contact else insertion_task(
        model, task, cases if args.cases_only or not planned else with_box_corner(task, cases))
    try:
        b = baseline_of(model, task, cases, args.dt_us / 1e6, say)
    except InfeasibleError as exc:
        if not planned:
            raise
        # the plans in the compliant contact do not need the rigid plan: they go on
        say(f"the rigid plan is infeasible ({exc}); the plans in the compliant contact go on")
        return without_rigid_plan(args, task, robot_path, cases, insertion, str(exc), say,
                                  start)
    # the recommended plan's first search (one core) runs beside the rigid plan and the
    # validation; the figures are drawn while the contact simulations run and enter last
    with cap_search(args, insertion, b) as cap:
        r, checks = solve(model, cases, b, args.N, args.dynamics == "linearised",
                          args.dt_us / 1e6, say)
        profiles = reported_profiles(b, r)
        figures = [] if args.no_figures else [
            (plot_allowable, "fig_allowable_profiles.png",
             (b, {p.name: p.on(b.t) for p in profiles}),
             {"title": "Allowable insertion of every case and the profiles"}),
            (plot_loads, "fig_optimal_loads.png", (cases, r.profile), {})]
        with drawn_aside(figures) as figures_into:
            contact = {} if insertion is None else validate(insertion, task, profiles, say)
            recommended, robustness, steps, cycle = plans_in_contact(args, model, task, cases,
                                                                     insertion, b, r, say, cap)
            with staged_output(args.out) as out:
                data = summary(task, robot_path, cases, b, r, checks, contact, args.N,
                               args.dynamics)
                files = write_outputs(out, args, data, cases, profiles, r, recommended,
                                      robustness, steps, cycle)
                files += figures_into(out)
    if not args.quiet:
        if cycle is not None:
            print_cycle_table(cycle.summary)
        print_table(cases, b, r, checks, contact, args.N, args.dynamics, args.out, files,
                    time.perf_counter() - start)
        print_recommended(recommended, robustness, steps)
    return 0


def with_box_corner(task: Task, cases: list[Case]) -> list[Case]:
    """The task's cases, and the misalignment box's deepest point where none of them is as
    deep: the plan handed out is safe over the box, and a plan for shallower cases alone
    would speed up while that point is still on the chamfer."""
    from ocp.problem.misalignments import deepest_case

    deepest = deepest_case(task, cases)
    if deepest in cases:
        return cases
    return [*cases, replace(deepest, name="corner",
                            label="the misalignment box's deepest point")]


def print_recommended(recommended, robustness, exchange) -> None:
    """The recommended plan's lines: how it was made safe over the uncertainty set, the set's
    finding, the per-case reference, and what to program."""
    if recommended is None:
        return
    failed = {k: v for k, v in recommended.parts.items() if not v.startswith(("built", "not"))}
    for part, why in failed.items():
        print(f"{part.replace('_', ' ')}: {why}")
    if exchange is not None:
        print(f"robust plan: {recommended.basis}; rounds: " + "; ".join(
            f"{r['round']}: {r['cycle_s'] * 1e3:.2f} ms, worst "
            f"{max(r['worst_ratio'], r['worst_exact_ratio'] or 0):.3f}" for r in exchange.rounds))
        print_yardsticks(exchange.yardsticks)
        print_costs(exchange)
    if robustness is not None:
        print(box_line(robustness))
    elif recommended.box is not None and recommended.box.get("fits_without_touching"):
        print(f"uncertainty set: every point of it fits the hole without touching (its deepest "
              f"point's chamfer end lies {-recommended.box['deepest_chamfer_end_m'] * 1e6:.3f} "
              f"µm above first contact): nothing to search")
    ref = recommended.optimum.reference if recommended.optimum is not None else None
    if ref:
        print(f"reference: the slowest case alone ({ref['slowest']}) needs "
              f"{ref['slowest_cycle_s'] * 1e3:.2f} ms; the optimum of the task's cases "
              f"takes {ref['ratio']:.3f} times that ({ref['what']})")
    print(recommended.instruction())


def print_yardsticks(sticks: dict) -> None:
    """The plans the robust one beats, safe at the same points."""
    for key, label in (("nominal_played_slower", "the nominal plan played slower"),
                       ("paper_made_safe", "the paper's strategy capped")):
        y = sticks.get(key)
        if not y:
            continue
        if "failed" in y:
            print(f"yardstick, {label}: {y['failed']}")
            continue
        print(f"yardstick, {label} to be safe at the same {sticks['points']} points: cycle "
              f"{y['cycle_s'] * 1e3:.2f} ms (worst {y['worst_ratio']:.3f}, exact "
              f"{y['worst_exact_ratio']:.3f})")


def print_costs(exchange) -> None:
    """What each uncertainty costs: the cycle if that range were its nominal value alone."""
    from ocp.problem.uncertainty import shown

    if not exchange.costs:
        return
    print(f"what each uncertainty costs (the robust plan {exchange.strategy.cycle_s * 1e3:.2f} "
          "ms; the cycle if that range were its nominal value alone, at most: the plan played "
          "faster until its scenarios, at that value, reach its margin):")
    for u, c in zip(exchange.space.numbers, exchange.costs):
        unit, factor, name = shown(u)
        print(f"  {name:<22} {u.lo * factor:.4g}–{u.hi * factor:.4g} {unit:<8} "
              f"{c['cycle_if_nominal_s'] * 1e3:8.2f} ms  (saves {c['saving_at_least_s'] * 1e3:.2f} "
              "ms or more)")


def without_rigid_plan(args: argparse.Namespace, task: Task, robot_path: Path,
                       cases: list[Case], insertion: InsertionTask, reason: str,
                       say: Progress, start: float) -> int:
    """The main command where the rigid plan (the paper's, under virtual loads) is infeasible:
    the recommended plan from the plans in the compliant contact alone (no min-curve, so no
    paper's strategy made safe: the largest safe constant speed starts the optimiser)."""
    from ocp.contact_plan.recommended import recommended_plan, robust_plan

    recommended = recommended_plan(insertion, None, args.servo_hz, say,
                                   reference=args.reference)
    robustness = steps = None
    if not args.cases_only:
        recommended, robustness, steps = robust_plan(insertion, uncertainty(args, task),
                                                     None, recommended, say=say)
    with staged_output(args.out) as out:
        data = {**task_summary(task, robot_path, cases),
                "rigid_plan": {"status": "infeasible", "reason": reason},
                "software": software()}
        files = write_outputs(out, args, data, cases, [], None, recommended, robustness, steps,
                              None)
    if not args.quiet:
        print(f"rigid plan (the paper's, under virtual loads): infeasible: {reason}")
        print(f"wrote {', '.join(files)} to {args.out} ({time.perf_counter() - start:.1f} s)")
        print_recommended(recommended, robustness, steps)
    return 0


def cap_search(args: argparse.Namespace, insertion: InsertionTask | None, b: Baseline
               ) -> AbstractContextManager:
    """The recommended plan's first search, on one core, started in a forked process so that
    the rigid plan and the validation's simulations run beside it
    (`recommended.paper_cap_search`); None where no plan is asked."""
    if insertion is None or args.no_recommended or not insertion.touching:
        return nullcontext()
    from ocp.contact_plan.recommended import paper_cap_search

    return paper_cap_search(insertion, b)


def plans_in_contact(args: argparse.Namespace, model: ScaraModel, task: Task, cases: list[Case],
                     insertion: InsertionTask | None, b: Baseline, r: MinTimeResult,
                     say: Progress, cap=None) -> tuple:
    """What the options ask under the compliant contact beyond the validation: the recommended
    plan (`cap`: its first search, started by `cap_search`), its search over the misalignment
    box and the robust steps, and the cycle; each None where not asked."""
    recommended = robustness = steps = cycle = None
    if insertion is not None and not args.no_recommended:
        from ocp.contact_plan.recommended import recommended_plan

        recommended = recommended_plan(insertion, b, args.servo_hz, say,
                                       reference=args.reference, cap_search=cap)
        if not args.cases_only:
            from ocp.contact_plan.recommended import robust_plan

            # the same insertion task: its rule's bound problems are built once
            recommended, robustness, steps = robust_plan(insertion, uncertainty(args, task),
                                                         b, recommended, say=say)
    if args.start_height is not None:
        from ocp.contact_plan.comparison import compare_strategies  # only the cycle needs it
        from ocp.contact_plan.insertion import InsertionTask

        cycle = compare_strategies(InsertionTask.of(model, task, cases, args.start_height),
                                   b, lambda: r, say)
    return recommended, robustness, steps, cycle


def write_outputs(out: Path, args: argparse.Namespace, data: dict, cases: list[Case],
                  profiles: list[SampledProfile], r: MinTimeResult, recommended, robustness,
                  steps: list[dict] | None, cycle) -> list[str]:
    """Every file but the figures drawn aside, into `out`; their names (no profiles.csv and
    loads.csv without a rigid plan, `r` None)."""
    files = ["summary.yaml"] + ([] if r is None else ["profiles.csv", "loads.csv"])
    if cycle is not None:
        data["cycle"] = cycle.summary
        files += write_cycle_outputs(out, cycle, figures=not args.no_figures)
    if recommended is not None:
        data["recommended"] = recommended.summary()
        if robustness is not None:
            data["recommended"]["robustness"] = robustness.summary()
        if steps is not None:
            data["recommended"]["exchange"] = steps.summary()
        write_recommended(out / "recommended.csv", recommended)
        files.append("recommended.csv")
        if robustness is not None:
            write_samples(out / "box_samples.csv", robustness)
            files.append("box_samples.csv")
            if not args.no_figures:
                plot_map(out / "fig_box_peaks.png", robustness, robustness.box,
                         robustness.cases.points, robustness.case_names)
                files.append("fig_box_peaks.png")
    (out / "summary.yaml").write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    if r is not None:
        write_profiles(out / "profiles.csv", profiles)
        write_loads(out / "loads.csv", cases, r.profile)
    return files


def uncertainty(args: argparse.Namespace, task: Task):
    """The set the plan handed out is safe over: the box × the files' ranges (the box alone
    with --nominal)."""
    from models.robot import DEFAULT_ROBOT, load_robot
    from ocp.problem.uncertainty import UncertaintySet

    robot = load_robot(args.robot or DEFAULT_ROBOT)
    return UncertaintySet.nominal(task, robot) if args.nominal else UncertaintySet(task, robot)


def box_line(search) -> str:
    """What the search over the uncertainty set found against the plan handed out."""
    space = search.box
    worst = search.worst.points[0]
    dx, dy, dtheta = worst[:3]
    values = "".join(f", {name}" for name in value_texts(space, worst))
    where = (f"worst found {search.worst_ratio:.3f} of its allowable at dx {dx * 1e6:.2f} µm, "
             f"dy {dy * 1e6:.2f} µm, dθz {dtheta * 1e3:.3f} mrad{values}")
    if search.safe:
        return (f"safe over: {space.describe()} (searched: {len(search.samples.ratio)} samples "
                f"and {len(search.climbs)} climbs; {where})")
    return (f"uncertainty set: NOT safe for every part: {search.exceed} of "
            f"{len(search.samples.ratio)} samples exceed the allowable, {where}")


def value_texts(space, point) -> list[str]:
    """Each uncertain number's value at a point, as shown."""
    from ocp.problem.uncertainty import shown

    out = []
    for u, v in zip(space.numbers, point[3:]):
        unit, factor, name = shown(u)
        out.append(f"{name} {v * factor:.4g}" + (f" {unit}" if unit else ""))
    return out


def write_recommended(path: Path, plan) -> None:
    """The recommended motion as a controller takes it: t from the approach's start, z from
    first contact (negative above it), ż of the chord leaving each sample."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", "z_m", "zdot_m_s"])
        for row in zip(plan.t, plan.z, plan.zdot):
            writer.writerow([f"{v:.12g}" for v in row])


if __name__ == "__main__":
    raise SystemExit(run(main))
