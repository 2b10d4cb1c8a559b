"""Where the fixture should go: the hole's place and the hand angle that minimise the rigid
minimum-time crossing over the task's workspace (task section `workspace:`).

    python -m studies.placement [--task FILE] [--grid 3,3,3] [--contact] [--out DIR]

A coarse grid of the region on the sweep engine (a local Dask cluster, or --scheduler), then
Nelder–Mead refinement from its best points (`ocp.placement` says how). Writes
placement.csv (every placement evaluated, with its stage), summary.yaml (the best placement,
its crossing against the paper's configuration, the search's settings) and
fig_placement.png (the map with the optimum marked). --contact adds the compliant-contact
validation of the rigid optimum at the best few placements.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

from ocp.fork_server import SWEEP_WORKER, start_fork_server

if __name__ == "__main__":
    # the local cluster's workers are forked from it: it imports the engine meanwhile
    start_fork_server(SWEEP_WORKER)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from models.errors import InputError  # noqa: E402
from models.robot import DEFAULT_ROBOT, load_robot  # noqa: E402
from ocp.placement import Placement, check_reachable, contact_check, find_placement  # noqa: E402
from ocp.problem.task import load_task  # noqa: E402
from ocp.sweep import SweepSettings, sweep_client  # noqa: E402
from studies._cli import (  # noqa: E402
    MAX_POINTS,
    MAX_WORKERS,
    Progress,
    check_arguments,
    check_count,
    common_arguments,
    run,
    staged_output,
)

COLUMNS = ["stage", "hole.elbow", "hole.x_m", "hole.y_m", "hole.phi_deg", "status", "T_opt_s",
           "T_min_s", "T_lower_s", "gain", "worst_case", "certified_by", "max_violation_m",
           "contact_verdict", "contact_peak_ratio", "contact_worst_case", "message"]


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.placement", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(parser, "results/placement")
    parser.add_argument("--task", type=Path, default=None,
                        help="task file (its workspace: section is the region)")
    parser.add_argument("-N", type=int, default=100, help="collocation intervals (default 100)")
    parser.add_argument("--grid", default="3,3,3", metavar="NX,NY,NPHI",
                        help="coarse grid: points along x, y and the hand angle (default 3,3,3)")
    parser.add_argument("--starts", type=int, default=2,
                        help="refinements from the best grid points (default 2)")
    parser.add_argument("--evals", type=int, default=30,
                        help="evaluations per refinement (default 30)")
    parser.add_argument("--robust", action="store_true",
                        help="with --contact: at each place validated, the recommended plan "
                             "too, safe over the uncertainty set (the box × the ranges the task "
                             "and robot state), as the main command hands it out")
    parser.add_argument("--contact", action="store_true",
                        help="validate the rigid optimum under the compliant contact at the best few")
    parser.add_argument("--best", type=int, default=3, help="--contact: how many (default 3)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local cluster: worker processes (default: one per core)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on the Dask cluster of this scheduler")
    args = parser.parse_args(argv)
    check_arguments(args)
    try:
        args.counts = tuple(int(v) for v in args.grid.split(","))
    except ValueError:
        raise InputError(f"--grid: expected NX,NY,NPHI, got {args.grid!r}") from None
    if len(args.counts) != 3 or min(args.counts) < 1:
        raise InputError(f"--grid: expected three counts >= 1, got {args.grid!r}")
    if math.prod(args.counts) > MAX_POINTS:      # Python integers: no overflow
        raise InputError(f"--grid: {args.grid} is {math.prod(args.counts)} places, more than "
                         f"the limit of {MAX_POINTS}")
    for name in ("starts", "evals", "best"):
        check_count(getattr(args, name), f"--{name}", 1, MAX_POINTS)
    if args.workers is not None:
        check_count(args.workers, "--workers", 1, MAX_WORKERS)
    return args


def described(row: dict) -> dict:
    keys = ("T_opt_s", "T_min_s", "worst_case", "certified_by", "max_violation_m", "status",
            "contact_verdict", "contact_peak_ratio", "contact_worst_case",
            "recommended_cycle_s", "recommended_over", "recommended_worst_ratio")
    place = Placement.of(row)
    return {"x_m": place.x_m, "y_m": place.y_m, "phi_deg": place.phi_deg, "elbow": place.elbow,
            **{k: row[k] for k in keys if row.get(k) is not None}}


def write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def figure(path: Path, result, elbows: tuple[int, ...]) -> None:
    """Per elbow, the shortest crossing over the hand angles at each grid place; the
    refinement's evaluations, the optimum (star) and the paper's configuration (+)."""
    fig, axes = plt.subplots(1, len(elbows), figsize=(5.2 * len(elbows), 4.3), squeeze=False)
    best, paper = Placement.of(result.best), Placement.of(result.paper)
    for ax, elbow in zip(axes[0], elbows):
        rows = [r for r in result.grid_rows if int(r["hole.elbow"]) == elbow]
        xs = sorted({r["hole.x_m"] for r in rows})
        ys = sorted({r["hole.y_m"] for r in rows})
        T = np.full((len(ys), len(xs)), np.nan)
        for r in rows:
            if r.get("T_opt_s") is not None:
                j, i = ys.index(r["hole.y_m"]), xs.index(r["hole.x_m"])
                T[j, i] = np.nanmin([T[j, i], r["T_opt_s"] * 1e3])
        if np.isfinite(T).any():
            im = ax.pcolormesh(np.array(xs) * 1e3, np.array(ys) * 1e3, T, shading="nearest")
            fig.colorbar(im, ax=ax, label="shortest crossing over φ [ms]")
        else:
            counts = {s: sum(r["stage"] == s for r in rows) for s in ("failed", "pruned")}
            why = sorted({r["status"] for r in rows if r["stage"] == "failed"})
            ax.text(0.5, 0.5, f"no place solved: {counts['failed']} failed "
                    f"({', '.join(why)}), {counts['pruned']} pruned", ha="center",
                    va="center", transform=ax.transAxes, wrap=True)
            if xs and ys and xs[0] < xs[-1] and ys[0] < ys[-1]:
                ax.set_xlim(xs[0] * 1e3, xs[-1] * 1e3)
                ax.set_ylim(ys[0] * 1e3, ys[-1] * 1e3)
        walk = [Placement.of(r) for r in result.refine_rows if int(r["hole.elbow"]) == elbow]
        if walk:
            ax.plot([p.x_m * 1e3 for p in walk], [p.y_m * 1e3 for p in walk], ".", ms=3,
                    color="w", alpha=0.7, label="refinement")
        if best.elbow == elbow:
            ax.plot(best.x_m * 1e3, best.y_m * 1e3, "*", ms=15, color="r", mec="k",
                    label=f"optimum, φ = {best.phi_deg:.1f}°: {result.best['T_opt_s'] * 1e3:.3f} ms")
        if paper.elbow == elbow:
            ax.plot(paper.x_m * 1e3, paper.y_m * 1e3, "+", ms=12, mew=2, color="k",
                    label=f"paper, φ = {paper.phi_deg:.1f}°: {result.paper['T_opt_s'] * 1e3:.3f} ms")
        ax.set_title(f"elbow {'+' if elbow > 0 else '−'} (θ2 {'>' if elbow > 0 else '<'} 0)")
        ax.set_xlabel("hole x [mm]")
        ax.set_ylabel("hole y [mm]")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = arguments(argv)
    say = Progress(args.quiet)
    task = load_task(args.task)
    robot = load_robot(args.robot or DEFAULT_ROBOT)
    workspace = task.workspace
    check_reachable(workspace, robot)
    settings = SweepSettings.of(args.task, args.robot, args.N)
    start = time.perf_counter()
    with sweep_client(args.scheduler, args.workers) as client:
        say(f"grid {args.grid} over x {list(workspace.x_m)} m, y {list(workspace.y_m)} m, "
            f"φ {list(workspace.phi_deg)}°, elbow {', '.join(f'{e:+d}' for e in workspace.elbows)}")
        result = find_placement(workspace, robot, settings, client, args.counts, args.starts,
                                args.evals, progress=not args.quiet)
        contact = []
        if args.contact:
            places = list(dict.fromkeys([Placement.of(result.best), *result.starts,
                                         Placement.of(result.paper)]))[:args.best + 1]
            say(f"contact validation at {len(places)} placements")
            contact = contact_check(places, settings, client, robust=args.robust)
    elapsed = time.perf_counter() - start
    rows = [*result.grid_rows, *result.refine_rows, result.best, result.paper,
            *[{**r, "stage": "contact"} for r in contact]]
    stages = {s: sum(r["stage"] == s for r in rows) for s in dict.fromkeys(r["stage"] for r in rows)}
    summary = {
        "best": described(result.best), "paper_configuration": described(result.paper),
        "gain_vs_paper": float(result.gain),
        "workspace": {"x_m": list(workspace.x_m), "y_m": list(workspace.y_m),
                      "phi_deg": list(workspace.phi_deg), "elbows": list(workspace.elbows)},
        "search": {"grid": list(args.counts), "N": args.N, "refinement": "Nelder-Mead (scipy), "
                   "bounded to the workspace, on the retargeted planner", "starts":
                   [described(r) for r in result.grid_rows if Placement.of(r) in result.starts],
                   "evaluations_per_start": args.evals, "evaluations": stages,
                   "elapsed_s": round(elapsed, 1)},
        "contact": [described(r) for r in contact],
        "task": task.raw, "robot": robot.as_dict(),
    }
    with staged_output(args.out) as out:
        write_csv(out / "placement.csv", rows)
        (out / "summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False,
                                                         allow_unicode=True))
        figure(out / "fig_placement.png", result, workspace.elbows)
    if not args.quiet:
        b, p = Placement.of(result.best), Placement.of(result.paper)
        print(f"best placement: hole at ({b.x_m:.4f}, {b.y_m:.4f}) m, hand at {b.phi_deg:.2f}°, "
              f"elbow {b.elbow:+d}: crossing {result.best['T_opt_s'] * 1e3:.4f} ms "
              f"(worst case {result.best['worst_case']}, verified violation "
              f"{result.best['max_violation_m']:.1e} m)")
        print(f"paper's configuration: ({p.x_m:.4f}, {p.y_m:.4f}) m, {p.phi_deg:.2f}°, elbow "
              f"{p.elbow:+d}: {result.paper['T_opt_s'] * 1e3:.4f} ms; the best is "
              f"{result.gain:.1%} faster")
        print("evaluations: " + ", ".join(f"{n} {s}" for s, n in stages.items())
              + f"; {elapsed:.1f} s")
        for r in contact:
            print(f"  contact at ({r['hole.x_m']:.4f}, {r['hole.y_m']:.4f}) m, "
                  f"{r['hole.phi_deg']:.2f}°: " + (
                      f"the rigid optimum is {r['contact_verdict']} in the whole hole, peak/"
                      f"allowable {r['contact_peak_ratio']:.2f} (case {r['contact_worst_case']})"
                      if r["status"] == "ok" else r["message"]))
        print(f"wrote placement.csv, summary.yaml, fig_placement.png to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
