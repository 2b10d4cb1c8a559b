"""Parameter sweeps of the minimum-time insertion, on Dask.

    python -m studies.sweep --param chamfer_deg=15:75:13 --param mu=0,0.1,0.2,0.3 --out DIR
    python -m studies.sweep --file sweep.yaml --out DIR
    python -m studies.sweep --file sweep.yaml --scheduler tcp://HOST:8786 --out DIR
    python -m studies.sweep --file sweep.yaml --resume DIR

The grid is the product of the parameters' values; each point is the main command's job
(`ocp.sweep` describes the names, the values and how the points are solved). By default the
command starts a local Dask cluster, one single-threaded worker process per core, and stops
it at the end; `--scheduler ADDRESS` runs the same sweep on a running cluster (`dask
scheduler`, and `dask worker ADDRESS` on each machine, the project installed there). Rows
are streamed to DIR/in_progress/ as they arrive (Parquet parts and a CSV); at the end DIR
holds results.parquet and results.csv (one row per point, in grid order), points.yaml and
sweep.yaml. `--resume DIR` skips the points already there. A point that fails is recorded
with its status and message; the sweep goes on. A failure of the machine rather than the
point (a process that cannot start, twice) stops the sweep with exit status 4; the rows done
stay in DIR/in_progress/ for --resume. `--point-timeout S` (default 600): a point
not done in S seconds is recorded as `timeout` (and solved again by --resume).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from ocp.fork_server import SWEEP_WORKER, start_fork_server

if __name__ == "__main__":
    # the local cluster's workers are forked from it: it imports the engine meanwhile
    start_fork_server(SWEEP_WORKER)

from models.errors import InputError  # noqa: E402
from models.parameters import read_yaml  # noqa: E402
from ocp.sweep import (  # noqa: E402
    POINT_TIMEOUT_S,
    STRETCH,
    check_names,
    grid,
    parse_param,
    parse_values,
    run_sweep,
    sweep_client,
    walk_order,
)
from studies._cli import (  # noqa: E402
    MAX_INTERVALS,
    MAX_POINTS,
    MAX_WORKERS,
    check_count,
    check_out,
    check_range,
    run,
    staged_output,
)
from studies._sweep_files import SweepFiles, point_key, text_digest  # noqa: E402

MAX_POINT_TIMEOUT_S = 86_400.0   # a day: a longer limit is no limit


def check_values(values: list, where: str) -> None:
    """A sweep file's values: at least one, numbers finite (a YAML .nan would fail every
    point only after the cluster is up)."""
    if not values:
        raise InputError(f"{where}: no values")
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise InputError(f"{where}: {v!r} is not a finite number")
        if not isinstance(v, (int, float, str)):
            raise InputError(f"{where}: expected numbers or names, got {v!r}")


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m studies.sweep", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--param", action="append", default=[], help="name=values (repeat)")
    parser.add_argument("--file", type=Path, help="YAML sweep file: {params: {name: values}}")
    parser.add_argument("--task", type=Path, default=None, help="base task file")
    parser.add_argument("--robot", type=Path, default=None, help="base robot file")
    parser.add_argument("-N", type=int, default=100, help="collocation intervals (default 100)")
    parser.add_argument("--contact", action="store_true",
                        help="also validate each optimum under the compliant contact")
    parser.add_argument("--robust", action="store_true",
                        help="also each point's recommended plan, as the main command hands it "
                             "out: safe over the point's uncertainty set (the box × the ranges "
                             "its task and robot state); a minute or two a point")
    parser.add_argument("--workers", type=int, default=None,
                        help="local cluster: worker processes (default: one per core)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on the Dask cluster of this scheduler (tcp://host:8786)")
    parser.add_argument("--resume", type=Path, default=None, metavar="DIR",
                        help="go on with the sweep in DIR: skip the points already there")
    parser.add_argument("--stretch", type=int, default=None,
                        help=f"neighbouring points per task (default {STRETCH}, fewer for a "
                             "sweep of under 40 points)")
    parser.add_argument("--point-timeout", type=float, default=POINT_TIMEOUT_S, metavar="S",
                        help=f"a point not done in S seconds is recorded as timeout and the "
                             f"sweep goes on (default {POINT_TIMEOUT_S:g})")
    parser.add_argument("--cold", action="store_true",
                        help="no warm start: every solve from its own baseline alone")
    parser.add_argument("--out", type=Path, default=Path("results/sweep"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    params: dict[str, list] = {}
    if args.file:
        data = read_yaml(args.file, "sweep")
        if not isinstance(data, dict) or not isinstance(data.get("params"), dict):
            raise InputError(f"sweep.params: expected a mapping of parameter: values in "
                             f"{args.file}")
        if not data["params"]:
            raise InputError(f"sweep.params: no parameters in {args.file}")
        for name, values in data["params"].items():
            params[name] = (parse_values(values, name) if isinstance(values, str)
                            else list(values if isinstance(values, list) else [values]))
            check_values(params[name], f"sweep.params.{name}")
    for text in args.param:
        name, values = parse_param(text)
        check_values(values, f"--param {name}")
        params[name] = values
    if not params:
        raise InputError("--param: give at least one parameter (or --file)")
    size = 1
    for values in params.values():
        size *= len(values)
    if size > MAX_POINTS:
        raise InputError(f"--param: {size} points is more than the limit of {MAX_POINTS}")
    check_count(args.N, "-N", 5, MAX_INTERVALS)
    if args.workers is not None:
        check_count(args.workers, "--workers", 1, MAX_WORKERS)
    if args.workers is not None and args.scheduler:
        raise InputError("--workers: not with --scheduler (the cluster has its own workers)")
    check_range(args.point_timeout, "--point-timeout", 0.0, MAX_POINT_TIMEOUT_S, "s",
                low_open=True)
    if args.stretch is not None and args.stretch < 1:
        raise InputError(f"--stretch: at least 1, got {args.stretch}")
    if args.resume is not None and not args.resume.is_dir():
        raise InputError(f"--resume: {str(args.resume)!r} is not a directory")
    check_out(args.resume if args.resume is not None else args.out,
              "--resume" if args.resume is not None else "--out")
    args.params = params
    return args


def main(argv: list[str] | None = None) -> int:
    args = arguments(argv)
    points = grid(args.params)
    check_names(list(args.params), args.task, args.robot)   # before hours of work
    start = time.perf_counter()
    out = args.resume if args.resume is not None else args.out
    names = list(args.params)
    settings = {"N": args.N, "contact": args.contact, "robust": args.robust,
                "warm_start": not args.cold,
                "task": text_digest(args.task), "robot": text_digest(args.robot)}
    files = SweepFiles(out, args.params, settings, args.contact, resume=args.resume is not None,
                       robust=args.robust)
    done = files.done() if args.resume is not None else {}
    # the points left, in the whole grid's walk order (a subset is not a grid to walk)
    todo = [points[i] for i in walk_order(points) if point_key(points[i], names) not in done]
    if not args.quiet and done:
        print(f"resuming {out}: {len(points) - len(todo)} of {len(points)} points already there")
    with sweep_client(args.scheduler, args.workers) as client:
        files.start()   # once the cluster is there: a refused address leaves nothing behind
        new = run_sweep(todo, args.task, args.robot, args.N, args.contact,
                        progress=not args.quiet, warm_start=not args.cold, client=client,
                        on_rows=files.append, stretch=args.stretch,
                        point_timeout=args.point_timeout, robust=args.robust)
    found = {**done, **{point_key(r, names): r for r in new}}
    rows = [found[point_key(p, names)] for p in points]
    with staged_output(out) as staged:
        files.write_tables(staged, rows)
    files.finish()
    if not args.quiet:
        ok = sum(r["status"] == "ok" for r in rows)
        print(f"{len(rows)} points, {ok} ok, {len(rows) - ok} recorded as failed; "
              f"{time.perf_counter() - start:.1f} s; wrote results.parquet, results.csv, "
              f"points.yaml, sweep.yaml to {out}")
        for r in rows:
            if r["status"] != "ok":
                print(f"  {r['status']}: " + ", ".join(f"{k}={r[k]}" for k in args.params)
                      + f": {r['message']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
