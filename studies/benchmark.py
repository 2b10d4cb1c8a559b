"""Speed of the minimum-time problem: medians over repeated runs.

    python -m studies.benchmark [--repeats 5] [-N 50 100 200] [--dynamics both]

For each N and each robot model inside the optimiser (nonlinear, linearised) on the default
task: the NLP build time, IPOPT's solve time and iterations, T*, and the verification time
(DOP853 on the 10x finer grid); the baseline (step responses, min-curve) is timed once per
repeat. A benchmark, not a test: it prints, it does not assert.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from models.robot import load_robot
from models.scara import ScaraModel
from ocp.baseline import plan_baseline
from ocp.cases import build_cases
from ocp.min_time import MinTimePlanner
from ocp.task import load_task
from ocp.verification import verify
from studies._cli import Progress, run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studies.benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("-N", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--dynamics", choices=("both", "nonlinear", "linearised"), default="both")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    say = Progress(args.quiet)
    model = ScaraModel(load_robot())
    cases = build_cases(load_task())
    models = {"both": (False, True), "nonlinear": (False,), "linearised": (True,)}[args.dynamics]

    baseline_s = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        b = plan_baseline(model, cases)
        baseline_s.append(time.perf_counter() - start)
    T_min = b.reference.crossing
    print(f"default task, {len(cases)} cases, 2-core machine; medians of {args.repeats} runs")
    print(f"baseline (step responses, min-curve): {np.median(baseline_s):.3f} s; "
          f"T_min = {T_min * 1e3:.9f} ms")
    print(f"{'model':<11} {'N':>4} {'build s':>8} {'solve s':>8} {'iter':>5} {'T* ms':>13} "
          f"{'T*/T_min-1':>11} {'verify s':>9} {'total s':>8}  status")
    T_star: dict[tuple[bool, int], float] = {}
    for linear in models:
        for N in args.N:
            rows = []
            profile = None
            for k in range(args.repeats):
                say(f"{'linearised' if linear else 'nonlinear'} N = {N}, run {k + 1}")
                start = time.perf_counter()
                planner = MinTimePlanner(model, cases, b.H, T_min, N=N, linear=linear)
                build = time.perf_counter() - start
                guess, nodes = planner.guess(b, np.inf, np.inf)
                sol = planner.nlp.solve(guess, nodes)
                if profile is None:  # the profile handed out (plan solves again: once)
                    profile = planner.plan(b).profile
                start = time.perf_counter()
                verify(model, cases, profile)
                check = time.perf_counter() - start
                rows.append((build, sol.solve_s, sol.iterations, sol.T, check, sol.status))
            build, solve, iters, T, check = (float(np.median([r[j] for r in rows]))
                                             for j in range(5))
            T_star[(linear, N)] = T
            name = "linearised" if linear else "nonlinear"
            print(f"{name:<11} {N:4d} {build:8.3f} {solve:8.3f} {iters:5.0f} {T * 1e3:13.9f} "
                  f"{T / T_min - 1:11.2e} {check:9.3f} {build + solve + check:8.3f}  "
                  f"{rows[-1][5]}")
    for N in args.N:
        if (False, N) in T_star and (True, N) in T_star:
            print(f"N = {N}: linearised vs nonlinear T* differ by "
                  f"{T_star[(True, N)] / T_star[(False, N)] - 1:+.2e} (relative)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
