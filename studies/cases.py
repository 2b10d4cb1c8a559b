"""The allowable insertion of every misalignment case and the paper's plan (Fig. 12).

    python -m studies.cases --chamfer 45 [--task FILE] [--signs all] [--out DIR]

Prints the per-case table (depth, step crossing time, overshoot past alignment), the worst
case, the min-curve's crossing time T_min and the constant-speed violation; writes
`cases.csv`, `curves.csv` and `fig12_allowable_insertion.png`.
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

from ocp.rigid_plan.baseline import Baseline, plan_baseline
from studies._cli import (
    Progress,
    check_arguments,
    common_arguments,
    run,
    staged_output,
    task_arguments,
    task_inputs,
)
from studies._reports import plot_allowable


def case_rows(b: Baseline) -> list[dict]:
    rows = []
    for i, (c, r) in enumerate(zip(b.cases, b.responses)):
        rows.append({
            "case": c.name, "label": c.label,
            "dx_m": c.misalignment[0], "dy_m": c.misalignment[1], "dtheta_rad": c.misalignment[2],
            "Fx_N": c.load_step[0], "Fy_N": c.load_step[1], "tau_z_Nm": c.load_step[2],
            "depth_m": c.depth, "step_crossing_s": b.step_crossing[i],
            "crossing_in_min_curve_s": b.curve.crossings[i],
            "overshoot_m": r.overshoot(b.curve.crossings[i]),
            "constant_speed_violation_m": float(b.constant_speed_violation[i]),
        })
    return rows


def print_case_table(b: Baseline) -> None:
    print(f"{'case':<6} {'misalignment':<42} {'depth µm':>9} {'t_i ms':>10} "
          f"{'τ_i ms':>10}  overshoot past alignment")
    for row in case_rows(b):
        mis = (f"dx {row['dx_m'] * 1e3:.3f} mm, dy {row['dy_m'] * 1e3:.3f} mm, "
               f"dθ {row['dtheta_rad'] * 1e3:.2f} mrad")
        over = ", ".join(f"{k} {v * 1e6:.1f} {'µrad' if k == 'theta' else 'µm'}"
                         for k, v in row["overshoot_m"].items())
        print(f"{row['case']:<6} {mis:<42} {row['depth_m'] * 1e6:9.4f} "
              f"{row['step_crossing_s'] * 1e3:10.6f} {row['crossing_in_min_curve_s'] * 1e3:10.6f}"
              f"  {over}")
    w = b.cases[b.worst]
    print(f"worst case: {w.name} ({w.label}), t = {b.step_crossing[b.worst] * 1e3:.6f} ms")
    print(f"H = {b.H * 1e6:.4f} µm; min-curve T_min = {b.curve.T * 1e3:.6f} ms; constant speed "
          f"{b.H / b.curve.T * 1e3:.3f} mm/s violates the compatibility by up to "
          f"{b.constant_speed_violation.max() * 1e6:.3f} µm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studies.cases", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/cases")
    task_arguments(parser)
    args = parser.parse_args(argv)
    check_arguments(args)
    say = Progress(args.quiet)
    task, model, cases = task_inputs(args)
    say(f"step responses of {len(cases)} cases at chamfer {np.degrees(task.chamfer):g} deg")
    b = plan_baseline(model, cases, dt_export=args.dt_us * 1e-6)
    with staged_output(args.out) as out:
        rows = case_rows(b)
        with (out / "cases.csv").open("w", newline="") as fh:
            writer = csv.writer(fh)
            over = ["overshoot_x_m", "overshoot_y_m", "overshoot_theta_rad"]
            writer.writerow([k for k in rows[0] if k != "overshoot_m"] + over)
            for row in rows:
                writer.writerow([v for k, v in row.items() if k != "overshoot_m"]
                                + [row["overshoot_m"].get(k.split("_")[1], "") for k in over])
        with (out / "curves.csv").open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["t_s", *[f"g_{c.name}_m" for c in b.cases], "z_min_curve_m"])
            z = b.min_curve.on(b.fine)
            for k, tk in enumerate(b.fine):
                writer.writerow([f"{tk:.9g}", *[f"{r.g[k]:.9g}" for r in b.responses],
                                 f"{z[k]:.9g}"])
        plot_allowable(out / "fig12_allowable_insertion.png", b)
    if not args.quiet:
        print_case_table(b)
        print(f"wrote cases.csv, curves.csv, fig12_allowable_insertion.png to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
