"""The experiment of Section 4, in simulation with the compliant contact (Figs. 14–16).

    python -m studies.experiment [--case h] [--slow 0.05] [--task FILE] [--robot FILE] [--out DIR]

Compares (i) the conventional insertion, one speed (5 % of the z axis's full speed) for the
approach and the chamfer crossing, with (ii) the paper's varying-speed insertion: full speed
for the approach, a stop at first contact, then the min-curve. Every case is driven through
the compliant chamfer contact from first contact; the contact force in z (the vertical
reaction on the insertion axis), the moment about z and the force in y of one case are drawn
for both strategies as in Figs. 14–16, and the paper's claims 6 and 7 are printed beside the
model's numbers. The z axis's full speed and acceleration come from the robot file, the
approach height from the task file; all three are assumed values (the paper gives none).
Writes summary.yaml, experiment.csv and fig14–fig16. Exit status: 0, 2 bad input, 3 infeasible.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np
import yaml

from models.contact import ContactResponse
from models.errors import InputError
from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.strategies import Strategy, constant_speed_strategy, stop_and_cross_strategy
from ocp.problem.cases import build_cases
from ocp.problem.task import Task, load_task
from ocp.rigid_plan.baseline import plan_baseline
from studies._cli import (
    Progress,
    check_arguments,
    common_arguments,
    run,
    staged_output,
    task_arguments,
)
from studies._reports import pyplot


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.experiment", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/experiment")
    task_arguments(parser)
    parser.add_argument("--case", default="h",
                        help="the case drawn in Figs. 14-16 (default h: dx = dy and dθz, the one "
                             "that presses in x, y and θz under both strategies)")
    parser.add_argument("--slow", type=float, default=0.05,
                        help="the conventional insertion's speed as a fraction of full speed "
                             "(default 0.05, the paper's 5 %%)")
    args = parser.parse_args(argv)
    if not 0.0 < args.slow <= 1.0:
        raise InputError(f"--slow: a fraction of full speed in (0, 1], got {args.slow:g}")
    check_arguments(args)
    return args


def first_peak(y: np.ndarray) -> float:
    """The peak of the first contact transient: the running maximum at the first time the
    signal falls 10 % below it (once it has risen above 5 % of its overall peak)."""
    y = np.abs(y)
    top = y.max()
    if top <= 0.0:
        return 0.0
    running = np.maximum.accumulate(y)
    falling = np.flatnonzero((running > 0.05 * top) & (y < 0.9 * running))
    return float(running[falling[0]] if falling.size else top)


SAME_CUT = 1e-6   # two reductions closer than this are the same (roundoff decides below it)


def reduction(before: float, after: float) -> float:
    return 1.0 - after / before if before > 0.0 else float("nan")


def allowable_vertical(task: Task) -> float:
    """The vertical reaction at the allowable face load (SPEC §2)."""
    if task.load_mode == "contact":
        return task.vertical_reaction()
    return task.allowable_lateral()[0] / task.tan_alpha


def strategy_numbers(s: Strategy, responses: list[ContactResponse]) -> dict:
    return {
        "contact_speed_m_s": float(s.contact_speed),
        "approach_s": float(s.approach_s),
        "planned_crossing_s": float(s.crossing_s),
        "insertion_s": float(s.insertion_s),
        "cycle_s": float(s.cycle_s),
        "cases": {r.case.name: {
            "first_contact_peak": {"Fz_N": first_peak(r.reaction), "Fx_N": first_peak(r.w[:, 0]),
                                   "Fy_N": first_peak(r.w[:, 1]),
                                   "tau_z_Nm": first_peak(r.w[:, 2])},
            "peak": {"Fz_N": r.peak_reaction, "Fx_N": float(r.peak_load[0]),
                     "Fy_N": float(r.peak_load[1]), "tau_z_Nm": float(r.peak_load[2])},
            "peak_ratio": float(r.peak_ratio),
            "in_hole_s": None if np.isnan(r.in_hole) else float(r.in_hole),
        } for r in responses},
    }


def claims(task: Task, case: str, slow: dict, fast: dict, slow_fraction: float) -> list[dict]:
    """Claims 6 and 7 (ERRATA) against the model's numbers: the drawn case's, and over every
    case that has the quantity (the paper's misalignment is unknown, so a verdict must not
    hang on the case chosen for the figures)."""
    fz_allow = allowable_vertical(task)
    names = list(slow["cases"])

    def peaks(k: str) -> list[tuple[str, float, float]]:
        """(case, first-contact peak at constant speed, with the varying speed) where the
        constant-speed peak is not zero."""
        out = []
        for c in names:
            a = slow["cases"][c]["first_contact_peak"][k]
            b = fast["cases"][c]["first_contact_peak"][k]
            if a > 1e-9:
                out.append((c, a, b))
        return out

    def cuts(k: str) -> dict[str, float]:
        return {c: reduction(a, b) for c, a, b in peaks(k)}

    def span(values: dict[str, float]) -> str:
        v = list(values.values())
        return f"{min(v):+.0%} to {max(v):+.0%} over {len(v)} cases"

    fz, tz, fy = cuts("Fz_N"), cuts("tau_z_Nm"), cuts("Fy_N")
    over = [a / fz_allow for _, a, _ in peaks("Fz_N")]
    a = slow["cases"][case]["first_contact_peak"]
    b = fast["cases"][case]["first_contact_peak"]
    ratio = fast["cycle_s"] / slow["cycle_s"]
    pct = f"{slow_fraction:.0%}"
    # on one face alone Fy = Fz tan α, so both are cut alike: equal to roundoff is not less
    same = [c for c in fy if abs(fy[c] - fz[c]) <= SAME_CUT]
    less = [c for c in fy if fy[c] < fz[c] - SAME_CUT]
    median_tz = float(np.median(list(tz.values()))) if tz else float("nan")

    def verdict(ok: bool, partly: bool = False) -> str:
        return "holds" if ok else ("partly" if partly else "does not hold")

    def drawn(k: str, unit: str, digits: int) -> str:
        if case not in (fz if k == "Fz_N" else tz if k == "tau_z_Nm" else fy):
            return f"case {case}: none"
        return (f"case {case} {a[k]:.{digits}f} -> {b[k]:.{digits}f} {unit} "
                f"({reduction(a[k], b[k]):+.0%})")

    return [
        {"claim": f"6a constant {pct} speed: excessive contact force at first contact (Fig. 14a)",
         "paper": "excessive",
         "model": f"first-contact Fz {min(over):.1f}-{max(over):.1f}x the allowable "
                  f"{fz_allow:.1f} N over {len(over)} cases (case {case}: {a['Fz_N']:.1f} N)",
         "verdict": verdict(min(over) > 1.0, max(over) > 1.0)},
        {"claim": "6b varying speed reduces it significantly (Fig. 14b)",
         "paper": "significantly reduced",
         "model": f"first-contact Fz {span(fz)}; {drawn('Fz_N', 'N', 1)}",
         "verdict": verdict(min(fz.values()) >= 0.25, max(fz.values()) > 0.0)},
        {"claim": "6c moment overshoot at first contact reduced by about 50 % (Fig. 15)",
         "paper": "about 50 %",
         "model": (f"first-contact |τz| {span(tz)}, median {median_tz:+.0%}; "
                   f"{drawn('tau_z_Nm', 'N m', 3)}") if tz else "no case has a moment",
         "verdict": verdict(0.3 <= median_tz <= 0.7, median_tz > 0.0)},
        {"claim": "6d the improvement in x and y is less marked than in z (Fig. 16)",
         "paper": "less marked",
         "model": (f"Fy cut less than Fz in {len(less)} of {len(fy)} cases, as much in "
                   f"{len(same)} (one face alone: Fy = Fz tan α); "
                   f"{drawn('Fy_N', 'N', 1)} against Fz "
                   f"{reduction(a['Fz_N'], b['Fz_N']):+.0%}") if fy else "no case has Fy",
         "verdict": verdict(len(less) == len(fy) > 0, 2 * len(less) >= len(fy) > 0)},
        {"claim": f"7 cycle about 1 s at constant {pct}, about 0.5 s varying (Section 4)",
         "paper": "1 s and 0.5 s (ratio 0.5)",
         "model": f"{slow['cycle_s']:.3f} s and {fast['cycle_s']:.3f} s (ratio {ratio:.2f})",
         "verdict": verdict(abs(slow["cycle_s"] - 1.0) <= 0.2 and abs(ratio - 0.5) <= 0.1,
                            ratio < 0.75)},
    ]


def plot_pair(path: Path, title: str, ylabel: str, limit: float | None,
              runs: list[tuple[str, ContactResponse, np.ndarray]]) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for ax, (label, r, y) in zip(axes, runs):
        ax.plot(r.t * 1e3, y, lw=1.0)
        if limit is not None:
            ax.axhline(limit, color="r", ls="--", lw=0.8, label=f"allowable {limit:.3g}")
            ax.legend(fontsize=8, loc="upper right")
        ax.set_ylabel(ylabel)
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since first contact [ms]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_series(path: Path, runs: list[tuple[str, ContactResponse]]) -> None:
    with path.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["strategy", "case", "t_s", "z_m", "Fz_N", "Fx_N", "Fy_N", "tau_z_Nm"])
        for name, r in runs:
            for k in range(len(r.t)):
                out.writerow([name, r.case.name, f"{r.t[k]:.9g}", f"{r.z[k]:.9g}",
                              f"{r.reaction[k]:.9g}",
                              *[f"{v:.9g}" for v in r.w[k]]])


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = arguments(argv)
    say = Progress(args.quiet)
    task = load_task(args.task, chamfer_deg=args.chamfer, signs=args.signs)
    robot_path = args.robot or DEFAULT_ROBOT
    robot = load_robot(robot_path)
    model = ScaraModel(robot)
    cases = build_cases(task)
    names = [c.name for c in cases]
    if args.case not in names:
        raise InputError(f"--case: {args.case!r} is not one of the task's cases {names}")
    insertion = InsertionTask.of(model, task, cases)
    law = insertion.law
    dt = args.dt_us / 1e6

    say(f"baseline: step responses and min-curve of {len(cases)} cases")
    b = plan_baseline(model, cases, dt_export=dt)
    slow = constant_speed_strategy(insertion, args.slow * robot.v_max)
    fast = stop_and_cross_strategy(insertion, b.min_curve)
    results = {}
    for s in (slow, fast):
        say(f"contact simulation: {s.name}, {len(cases)} cases, k_c = {law.stiffness:.3g} N/m")
        results[s.name] = insertion.responses(s.t, s.z)
    numbers = {s.name: strategy_numbers(s, results[s.name]) for s in (slow, fast)}
    table = claims(task, args.case, numbers[slow.name], numbers[fast.name], args.slow)

    i = names.index(args.case)
    pick = [(f"(a) {slow.name}", results[slow.name][i]), (f"(b) {fast.name}",
                                                          results[fast.name][i])]
    allow = cases[i].allowable
    label = f"case {args.case} ({cases[i].label}), k_c = {law.stiffness:.3g} N/m"
    summary = {
        "assumptions": {
            "z_full_speed_m_s": {"value": robot.v_max, "source": "robot file (assumed)"},
            "z_acceleration_m_s2": {"value": robot.a_max, "source": "robot file (assumed)"},
            "approach_height_m": {"value": task.approach_height, "source": "task file (assumed)"},
            "slow_fraction_of_full_speed": args.slow,
            "contact": {"stiffness_N_m": law.stiffness, "damping_s_m": law.damping,
                        "friction": law.friction},
            "stop": "at first contact (z = 0), robot at rest",
        },
        "H_m": float(b.H), "chamfer_end_m": float(insertion.chamfer_end),
        "final_depth_m": float(insertion.final_depth),
        "T_min_s": float(b.min_curve.crossing), "drawn_case": args.case,
        "strategies": numbers,
        "claims": table,
        "task": task.raw, "robot": str(robot_path),
    }
    with staged_output(args.out) as out:
        (out / "summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False,
                                                         allow_unicode=True))
        write_series(out / "experiment.csv", [(s.name, r) for s in (slow, fast)
                                              for r in results[s.name]])
        plot_pair(out / "fig14_contact_force_z.png", f"Contact force in z, {label} (Fig. 14)",
                  "Fz [N]", allowable_vertical(task) if allow[0] or allow[1] else None,
                  [(n, r, r.reaction) for n, r in pick])
        plot_pair(out / "fig15_moment_z.png", f"Contact moment about z, {label} (Fig. 15)",
                  "τz [N m]", allow[2] or None, [(n, r, r.w[:, 2]) for n, r in pick])
        plot_pair(out / "fig16_force_y.png", f"Contact force in y, {label} (Fig. 16)",
                  "Fy [N]", allow[1] or None, [(n, r, r.w[:, 1]) for n, r in pick])
    if not args.quiet:
        print_tables(cases, slow, fast, numbers, table, args.out, time.perf_counter() - start)
    return 0


def print_tables(cases, slow: Strategy, fast: Strategy, numbers: dict, table: list[dict],
                 out: Path, elapsed: float) -> None:
    print(f"{'strategy':<44} {'contact mm/s':>12} {'approach s':>10} {'crossing ms':>11} "
          f"{'cycle s':>8}")
    for s in (slow, fast):
        print(f"{s.name:<44} {s.contact_speed * 1e3:12.2f} {s.approach_s:10.4f} "
              f"{s.crossing_s * 1e3:11.4f} {s.cycle_s:8.4f}")
    print("first-contact peak Fz [N] / overall peak load ratio, per case")
    print(f"{'strategy':<44} " + " ".join(f"{c.name:>11}" for c in cases))
    for s in (slow, fast):
        per = numbers[s.name]["cases"]
        print(f"{s.name:<44} " + " ".join(
            f"{per[c.name]['first_contact_peak']['Fz_N']:6.1f}/{per[c.name]['peak_ratio']:4.2f}"
            for c in cases))
    print(f"{'claim':<78} {'paper':<26} {'model':<96} verdict")
    for row in table:
        print(f"{row['claim']:<78} {row['paper']:<26} {row['model']:<96} {row['verdict']}")
    print(f"wrote summary.yaml, experiment.csv, fig14_contact_force_z.png, fig15_moment_z.png, "
          f"fig16_force_y.png to {out} ({elapsed:.1f} s)")


if __name__ == "__main__":
    raise SystemExit(run(main))
