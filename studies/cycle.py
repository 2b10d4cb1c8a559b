"""The whole insertion cycle under the compliant contact: strategies side by side (issue 5).

    python -m studies.cycle [--chamfer 45] [--start-height 0.025] [--task FILE] [--robot FILE]

From rest at the start height above first contact (task file, `approach.height_m`) to the
end of the crossing (z = H), within the z axis's speed and acceleration limits (robot file),
every misalignment case driven through the compliant contact (`models.contact`):

  constant speed       one speed for the approach and the crossing, the largest at which
                       every case's contact load stays within the allowable one
  paper, as published  full-speed approach, stop at first contact, the min-curve
  paper, made safe     the same with the crossing's speed capped at the largest safe value
  rigid optimum        the same with the optimum of the rigid problem (`studies.min_time`),
                       uncapped: what the rigid plan does to the parts
  contact optimum      the contact-consistent minimum-time cycle (`ocp.contact_optimum`),
                       started from the paper's strategy made safe; never worse than it

The searches and the optimiser simulate with the compiled fixed-step simulator
(`models.contact_stepper`); every strategy reported is verified by the exact simulation
(CVODES, nonlinear robot, loads read every 10 µs). Writes summary.yaml, strategies.csv,
profiles.csv and two figures. Exit status: 0 done, 2 bad input, 3 infeasible.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import yaml

from models.contact import ContactLaw, ContactResponse, contact_law
from models.contact_stepper import ContactStepper
from models.errors import InputError
from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.baseline import Baseline, plan_baseline
from ocp.cases import Case, build_cases
from ocp.contact_optimum import contact_optimum
from ocp.min_time import MinTimePlanner, MinTimeResult
from ocp.strategies import (
    Strategy,
    largest_safe_cap,
    largest_safe_speed,
    stop_and_cross_strategy,
    strategy_responses,
)
from ocp.task import load_task
from ocp.validation import SETTLE
from studies._cli import Progress, common_arguments, run, staged_output
from studies.cases import task_arguments

TOLERANCE = 1.01   # a verified peak this far above the allowable still passes (issue 5)


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.cycle", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/cycle")
    task_arguments(parser)
    parser.add_argument("--start-height", type=float, default=None,
                        help="start height above first contact, m (default: the task's)")
    return parser.parse_args(argv)


class Verifier:
    """The exact simulation of every case under a strategy's contact profile, run once per
    profile (the searches' final checks are the table's)."""

    def __init__(self, model: ScaraModel, cases: list[Case], law: ContactLaw):
        self.model, self.cases, self.law = model, cases, law
        self.done: dict[bytes, list[ContactResponse]] = {}

    def responses(self, s: Strategy) -> list[ContactResponse]:
        key = s.t.tobytes() + s.z.tobytes()
        if key not in self.done:
            self.done[key] = strategy_responses(self.model, self.cases, self.law, s)
        return self.done[key]

    def peaks(self, s: Strategy) -> np.ndarray:
        return np.array([r.peak_ratio for r in self.responses(s)])


def compare_strategies(model: ScaraModel, cases: list[Case], law: ContactLaw, height: float,
                       b: Baseline, rigid: MinTimeResult, say=lambda s: None) -> dict:
    """The five strategies of the module docstring, each verified; the summary's `cycle`
    section (also written by `studies.min_time --start-height`) and what the figures need."""
    robot = model.robot
    v_max, a_max = robot.v_max, robot.a_max
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    stepper = ContactStepper(model, cases, law)
    timing["simulator_build_s"] = time.perf_counter() - t0
    verify = Verifier(model, cases, law)

    say("constant speed: the largest safe speed (Brent's method on the fast simulation)")
    t0 = time.perf_counter()
    constant = largest_safe_speed(model, cases, law, b.H, height, a_max, stepper=stepper,
                                  verify=verify.peaks)
    constant.name = f"constant speed {constant.contact_speed * 1e3:.3f} mm/s"
    timing["constant_speed_search_s"] = time.perf_counter() - t0
    say("paper's strategy: the largest safe cap on the min-curve's speed")
    t0 = time.perf_counter()
    paper_safe, cap = largest_safe_cap(model, cases, law, b.min_curve, b.H, height, v_max,
                                       a_max, stepper=stepper, verify=verify.peaks)
    paper_safe.name = f"paper, made safe (crossing capped at {cap * 1e3:.3f} mm/s)"
    timing["paper_cap_search_s"] = time.perf_counter() - t0
    paper = stop_and_cross_strategy(b.min_curve, height, v_max, a_max)
    paper.name = "paper, as published (min-curve)"
    unsafe = stop_and_cross_strategy(rigid.profile, height, v_max, a_max)
    unsafe.name = "rigid optimum (min-time NLP)"
    say(f"contact-consistent optimum: {len(cases)} cases in the loop, from the paper's made safe")
    optimum = contact_optimum(model, cases, law, b.H, height, v_max, a_max, start=paper_safe,
                              stepper=stepper, verify=verify.peaks, say=say)
    timing["contact_optimum_s"] = optimum.solve_s

    say("verification: every strategy through the exact contact, every case")
    t0 = time.perf_counter()
    strategies = [(constant, "constant speed"), (paper, "paper"), (paper_safe, "paper, safe"),
                  (unsafe, "rigid optimum"), (optimum.strategy, "contact optimum")]
    names = [c.name for c in cases]
    rows = [strategy_row(s, verify.peaks(s), kind, names) for s, kind in strategies]
    timing["verification_s"] = time.perf_counter() - t0
    paper_cycle = rows[2]["cycle_s"]
    best_heuristic = min(r["cycle_s"] for r in rows[:3] if r["safe"])
    return {
        "assumptions": {
            "start_height_m": height,
            "z_axis": {"v_max_m_s": v_max, "a_max_m_s2": a_max},
            "contact": {"stiffness_N_m": law.stiffness, "damping_s_m": law.damping,
                        "friction": law.friction},
            "tolerance": TOLERANCE,
            "assessed": f"up to each case's crossing, at most {SETTLE:g} x the crossing time "
                        "after z reaches H",
        },
        "strategies": rows,
        "contact_optimum": optimum.report(),
        "saving_vs_paper_made_safe": float(1.0 - rows[4]["cycle_s"] / paper_cycle),
        "saving_vs_best_safe_heuristic": float(1.0 - rows[4]["cycle_s"] / best_heuristic),
        "timing_s": timing,
        "_strategies": [s for s, _ in strategies],
        "_verify": verify,
    }


def strategy_row(s: Strategy, peaks: np.ndarray, kind: str, names: list[str]) -> dict:
    worst = float(peaks.max())
    return {"strategy": s.name, "kind": kind, "cycle_s": float(s.cycle_s),
            "approach_s": float(s.approach_s), "crossing_s": float(s.crossing_s),
            "contact_speed_m_s": float(s.contact_speed),
            "peak_ratio": dict(zip(names, map(float, peaks))),
            "worst_peak_ratio": worst, "safe": worst <= TOLERANCE}


def plot_profiles(path: Path, strategies: list[Strategy]) -> None:
    fig, (ax_z, ax_v) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for s in strategies:
        t = s.t * 1e3
        ax_z.plot(t, s.z * 1e6, label=f"{s.name} (cycle {s.cycle_s * 1e3:.1f} ms)")
        ax_v.plot(0.5 * (t[1:] + t[:-1]), np.diff(s.z) / np.diff(s.t) * 1e3)
    ax_z.set_ylabel("z [µm]")
    ax_v.set_ylabel("ż [mm/s]")
    ax_v.set_xlabel("time from first contact [ms] (log above 1 ms)")
    ax_v.set_xscale("symlog", linthresh=1.0)
    ax_v.set_yscale("symlog", linthresh=0.1)
    ax_v.set_xlim(left=0.0)
    ax_z.set_title("Insertion through the chamfer, from first contact")
    ax_z.legend(fontsize=7)
    for ax in (ax_z, ax_v):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_loads(path: Path, runs: list[tuple[Strategy, list[ContactResponse]]]) -> None:
    n = len(runs[0][1])
    cols = 4
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(12, 3 * rows), squeeze=False)
    for i in range(n):
        ax = axes[i // cols][i % cols]
        for s, responses in runs:
            r = responses[i]
            keep = r.crossing_phase
            ax.plot(r.t[keep] * 1e3, r.load_ratio[keep].max(axis=1), lw=0.8, label=s.name)
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(left=0.0)
        ax.set_title(f"case {runs[0][1][i].case.name}", fontsize=9)
        ax.set_ylim(0.0, 3.0)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("contact load / allowable")
    axes[-1][0].set_xlabel("time from first contact [ms]")
    axes[0][0].legend(fontsize=6)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle("Largest contact load / allowable per case (limit dashed; clipped at 3)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_profiles(path: Path, strategies: list[Strategy]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["strategy", "t_s", "z_m"])
        for s in strategies:
            w.writerows([s.name, f"{t:.9e}", f"{z:.9e}"] for t, z in zip(s.t, s.z))


def write_strategies(path: Path, rows: list[dict]) -> None:
    names = list(rows[0]["peak_ratio"])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["strategy", "kind", "cycle_s", "approach_s", "crossing_s",
                    "contact_speed_m_s", "worst_peak_ratio", "safe"]
                   + [f"peak_ratio_{n}" for n in names])
        for r in rows:
            w.writerow([r["strategy"], r["kind"], r["cycle_s"], r["approach_s"], r["crossing_s"],
                        r["contact_speed_m_s"], r["worst_peak_ratio"], r["safe"]]
                       + [r["peak_ratio"][n] for n in names])


def public(section: dict) -> dict:
    """The summary section without the objects kept for the figures."""
    return {k: v for k, v in section.items() if not k.startswith("_")}


def write_cycle_outputs(out: Path, section: dict) -> list[str]:
    """strategies.csv, cycle_profiles.csv and the two figures; their names."""
    strategies, verify = section["_strategies"], section["_verify"]
    write_strategies(out / "strategies.csv", section["strategies"])
    write_profiles(out / "cycle_profiles.csv", strategies)
    plot_profiles(out / "fig_cycle_profiles.png", strategies)
    plot_loads(out / "fig_cycle_loads.png", [(s, verify.responses(s)) for s in strategies])
    return ["strategies.csv", "cycle_profiles.csv", "fig_cycle_profiles.png",
            "fig_cycle_loads.png"]


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = arguments(argv)
    say = Progress(args.quiet)
    overrides = {} if args.start_height is None else {"approach.height_m": args.start_height}
    task = load_task(args.task, chamfer_deg=args.chamfer, signs=args.signs, **overrides)
    robot_path = args.robot or DEFAULT_ROBOT
    model = ScaraModel(load_robot(robot_path))
    cases = build_cases(task)
    law = contact_law(task)
    dt = args.dt_us / 1e6
    if not dt > 0.0:
        raise InputError(f"--dt-us: must be positive, got {args.dt_us:g}")

    say(f"baseline and rigid optimum: {len(cases)} cases")
    b = plan_baseline(model, cases, dt_export=dt)
    rigid = MinTimePlanner(model, cases, b.H, b.reference.crossing).plan(b, dt_export=dt)
    section = compare_strategies(model, cases, law, task.approach_height, b, rigid, say)
    summary = {"H_m": float(b.H), "T_min_rigid_s": float(b.min_curve.crossing),
               **public(section), "task": task.raw, "robot": str(robot_path)}
    with staged_output(args.out) as out:
        (out / "summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False,
                                                         allow_unicode=True))
        written = ["summary.yaml", *write_cycle_outputs(out, section)]
    if not args.quiet:
        print_table(section)
        print(f"wrote {', '.join(written)} to {args.out} ({time.perf_counter() - start:.1f} s)")
    return 0


def print_table(section: dict) -> None:
    rows = section["strategies"]
    names = list(rows[0]["peak_ratio"])
    print(f"{'strategy':52} {'cycle ms':>9} {'cross ms':>9} {'v_c mm/s':>9} "
          + " ".join(f"{n:>5}" for n in names) + "  safe")
    for r in rows:
        print(f"{r['strategy'][:52]:52} {r['cycle_s'] * 1e3:9.3f} {r['crossing_s'] * 1e3:9.3f} "
              f"{r['contact_speed_m_s'] * 1e3:9.3f} "
              + " ".join(f"{r['peak_ratio'][n]:5.2f}" for n in names)
              + f"  {'yes' if r['safe'] else 'NO'}")
    print(f"peak contact load / allowable per case, verified by the exact contact simulation; "
          f"safe: within {TOLERANCE:g}")
    opt = section["contact_optimum"]
    print(f"contact optimum: {opt['method']}; {opt['evaluations']} simulations in "
          f"{opt['solve_s']:.1f} s; " + "; ".join(
              f"from {r['start']}: " + (f"{r['cycle_s'] * 1e3:.2f} ms" if "cycle_s" in r
                                        else r["result"]) for r in opt["starts"]))
    print(f"the contact optimum saves {section['saving_vs_paper_made_safe']:.1%} of the paper's "
          f"cycle made safe and {section['saving_vs_best_safe_heuristic']:.1%} of the best safe "
          "heuristic's")


if __name__ == "__main__":
    raise SystemExit(run(main))
