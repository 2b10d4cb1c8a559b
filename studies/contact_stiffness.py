"""Sensitivity of the contact validation to the contact stiffness k_c.

    python -m studies.contact_stiffness [--k-min 1e5] [--k-max 1e8] [--points 7] [--out DIR]

The min-curve (the paper's profile, and the optimum of the rigid problem, which the command
also solves and includes when it differs) and the constant-speed profile are driven, each
continued to the final depth, through the contact of the whole hole of every case at k_c
spaced evenly in log between the bounds, and judged by the safety rule. Per k_c: the largest
load over the cases relative to the allowable, the worst case, the largest bound on every
later load, and the verdict. Writes contact_stiffness.csv, summary.yaml and
fig_contact_stiffness.png, with the task's default k_c marked.
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from models.errors import InputError
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.validation import validate_in_contact
from ocp.problem.task import STIFFNESS_RANGE, contact_law
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.min_time import MinTimePlanner
from studies._cli import (
    MAX_STIFFNESS_VALUES,
    Progress,
    check_arguments,
    check_count,
    common_arguments,
    run,
    staged_output,
    task_arguments,
    task_inputs,
)
from studies._reports import pyplot


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.contact_stiffness",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/contact_stiffness")
    task_arguments(parser)
    parser.add_argument("--k-min", type=float, default=1e5, help="N/m (default 1e5)")
    parser.add_argument("--k-max", type=float, default=1e8, help="N/m (default 1e8)")
    parser.add_argument("--points", type=int, default=7, help="values of k_c (default 7)")
    args = parser.parse_args(argv)
    check_arguments(args)
    low, high = STIFFNESS_RANGE
    if not (low <= args.k_min < args.k_max <= high):
        raise InputError(f"--k-min/--k-max: need {low:g} <= k_min < k_max <= {high:g} N/m, got "
                         f"{args.k_min:g}, {args.k_max:g}")
    check_count(args.points, "--points", 2, MAX_STIFFNESS_VALUES)
    return args


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = arguments(argv)
    say = Progress(args.quiet)
    task, model, cases = task_inputs(args)
    dt = args.dt_us / 1e6
    say("baseline and the rigid optimum")
    b = plan_baseline(model, cases, dt_export=dt)
    optimum = MinTimePlanner(model, cases, b.H, b.reference.crossing).plan(b, dt_export=dt)
    profiles = [b.min_curve, b.constant_speed]
    if not (np.array_equal(optimum.profile.t, b.min_curve.t)
            and np.array_equal(optimum.profile.z, b.min_curve.z)):
        profiles.append(optimum.profile)
    stiffness = np.logspace(np.log10(args.k_min), np.log10(args.k_max), args.points)
    base = InsertionTask.of(model, task, cases)
    rows = []
    for k in stiffness:
        insertion = replace(base, law=contact_law(task, float(k)))
        for p in profiles:
            say(f"k_c = {k:.3g} N/m: {p.name}")
            v = validate_in_contact(insertion, p)
            rows.append({"stiffness_N_m": float(k), "profile": p.name,
                         "peak_ratio": float(v.peak_ratio.max()),
                         "worst_case": cases[v.worst].name,
                         "later_bound_ratio": float(max(c.bound.ratio for c in v.verdict.cases)),
                         "verdict": v.verdict.status})
    with staged_output(args.out) as out:
        with (out / "contact_stiffness.csv").open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        (out / "summary.yaml").write_text(yaml.safe_dump(
            {"default_stiffness_N_m": task.contact_stiffness, "T_min_s": float(b.min_curve.crossing),
             "optimum_is_min_curve": len(profiles) == 2, "rows": rows, "task": task.raw},
            sort_keys=False, allow_unicode=True))
        plot(out / "fig_contact_stiffness.png", rows, [p.name for p in profiles],
             task.contact_stiffness)
    if not args.quiet:
        print(f"{'k_c N/m':>9} {'profile':<16} {'peak/allow':>10} {'worst':>5} "
              f"{'later bound':>11}  verdict")
        for r in rows:
            print(f"{r['stiffness_N_m']:9.3g} {r['profile']:<16} {r['peak_ratio']:10.2f} "
                  f"{r['worst_case']:>5} {r['later_bound_ratio']:11.2f}  {r['verdict']}")
        print(f"the optimum of the rigid problem is the min-curve: {len(profiles) == 2}")
        print(f"wrote contact_stiffness.csv, summary.yaml, fig_contact_stiffness.png to "
              f"{args.out} ({time.perf_counter() - start:.1f} s)")
    return 0


def plot(path: Path, rows: list[dict], names: list[str], k_default: float) -> None:
    """Peak ratio and the bound on every later load against k_c."""
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name in names:
        mine = [r for r in rows if r["profile"] == name]
        k = [r["stiffness_N_m"] for r in mine]
        ax1.plot(k, [r["peak_ratio"] for r in mine], "o-", label=name)
        ax2.plot(k, [r["later_bound_ratio"] for r in mine], "o-", label=name)
    for ax in (ax1, ax2):
        ax.axhline(1.0, color="r", ls="--", lw=0.8, label="allowable")
        ax.axvline(k_default, color="grey", lw=0.8)
        ax.set_xscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    ax1.set_ylabel("largest load / allowable")
    ax2.set_ylabel("bound on every later load / allowable")
    ax2.set_xlabel("contact stiffness k_c [N/m] (grey: the task's default)")
    ax1.set_title("Whole hole: peak load and the energy bound against k_c")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(run(main))
