"""Where the fixture should go: the hole's place on the table and the hand angle, within the
task's workspace, that minimise the crossing time of the rigid minimum-time problem
(`python -m studies.placement`; docs/MODEL.md §19).

Global first: a coarse grid of the region (each elbow allowed), on the sweep engine, in two
passes. The first solves every point's baseline and its relaxation (the worst case alone):
where the relaxation certifies the baseline, the point's minimum time is known; elsewhere
the relaxation's minimum time bounds it from below and the baseline's from above. The second
pass solves the full NLP only at the points whose lower bound is below the best time known:
no other point can hold the optimum, so the grid's best is exact without those solves.

Then local refinement from the best grid points: scipy's Nelder–Mead, bounded to the region,
over (x, y, φ) scaled to the region's box, the objective being the point's minimum time with
the worker's built planner retargeted to each placement (nothing rebuilt). Each start is one
task on the cluster. Derivative-free because the minimum time is a maximum over the cases'
crossings: it has kinks where the worst case changes, and the optimum often sits on one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from distributed import Client
from scipy.optimize import minimize

from models.errors import InfeasibleError, InputError
from models.kinematics import hand_position
from models.robot import RobotParameters
from ocp.problem.task import Workspace
from ocp.sweep import SweepSettings, grid, run_sweep, walk_order, worker_solver

AXES = ("hole.x_m", "hole.y_m", "hole.phi_deg")


@dataclass(frozen=True)
class Placement:
    """A fixture's place: the hole at (x, y) on the table, the hand at φ, an elbow (±1)."""

    x_m: float
    y_m: float
    phi_deg: float
    elbow: int

    def point(self) -> dict:
        return {"hole.elbow": self.elbow, "hole.phi_deg": self.phi_deg, "hole.x_m": self.x_m,
                "hole.y_m": self.y_m}

    @classmethod
    def of(cls, row: dict) -> Placement:
        return cls(float(row["hole.x_m"]), float(row["hole.y_m"]), float(row["hole.phi_deg"]),
                   int(row["hole.elbow"]))


def paper_placement(robot: RobotParameters) -> Placement:
    """The robot file's configuration θ0 as a placement."""
    x, y, phi = hand_position(robot, np.array(robot.theta0))
    return Placement(float(x), float(y), float(np.degrees(phi)), 1 if robot.theta0[1] > 0 else -1)


def check_reachable(workspace: Workspace, robot: RobotParameters) -> None:
    """Refuse, before the cluster starts, a workspace the arm cannot reach anywhere: the
    hole's places lie all outside the annulus |a1 - a2| < r < a1 + a2."""
    (x0, x1), (y0, y1) = workspace.x_m, workspace.y_m
    nearest = np.hypot(np.clip(0.0, x0, x1), np.clip(0.0, y0, y1))
    farthest = max(np.hypot(x, y) for x in (x0, x1) for y in (y0, y1))
    inner, outer = abs(robot.a1 - robot.a2), robot.a1 + robot.a2
    if nearest >= outer or farthest <= inner:
        raise InputError(f"task.workspace: x_m {list(workspace.x_m)}, y_m {list(workspace.y_m)} "
                         f"lies outside the arm's reach {inner:g}-{outer:g} m")


def coarse_grid(workspace: Workspace, counts: tuple[int, int, int]) -> dict[str, list]:
    """The grid's values per parameter (a fixed coordinate, lo = hi, has one)."""
    params: dict[str, list] = {"hole.elbow": list(workspace.elbows)}
    spans = {"hole.phi_deg": (workspace.phi_deg, counts[2]), "hole.x_m": (workspace.x_m, counts[0]),
             "hole.y_m": (workspace.y_m, counts[1])}
    for name, ((lo, hi), n) in spans.items():
        params[name] = [float(v) for v in np.linspace(lo, hi, n if hi > lo else 1)]
    return params


def crossing(row: dict) -> float | None:
    """A row's minimum time, if known."""
    return row.get("T_opt_s") if row.get("status") == "ok" else None


def search_grid(params: dict[str, list], settings: SweepSettings, client: Client,
                progress: bool = True) -> list[dict]:
    """Every grid point's row, in grid order; `stage` says how it was decided: `certified`
    (the relaxation certified the baseline), `solved` (the full NLP), `pruned` (its lower
    bound is no better than the best time found: T_opt_s left empty), or `failed`."""
    points = grid(params)
    quick = replace(settings, full=False, verify=False)
    rows = run_sweep(points, progress=progress, client=client, settings=quick)
    known = [crossing(r) if crossing(r) is not None else r["T_min_s"] for r in rows
             if r["status"] == "ok"]
    best = min(known) if known else np.inf
    order = walk_order(points)
    open_ = [i for i in order if rows[i]["status"] == "ok" and crossing(rows[i]) is None
             and rows[i]["T_lower_s"] < best]
    solved = run_sweep([points[i] for i in open_], progress=progress, client=client,
                       settings=replace(settings, verify=False))
    for i, row in zip(open_, solved):
        rows[i] = {**row, "stage": "solved"}
    for row in rows:
        if "stage" not in row:
            row["stage"] = ("failed" if row["status"] != "ok" else
                            "certified" if crossing(row) is not None else "pruned")
    return rows


def refine(settings: SweepSettings, start: Placement, T_start: float, workspace: Workspace,
           step: tuple[float, float, float], max_evals: int = 30) -> list[dict]:
    """Nelder–Mead from `start` within the workspace's box (its elbow kept), on this
    worker's planners; returns every evaluation's row, in the order made (one task)."""
    solver = worker_solver(replace(settings, verify=False))
    box = [workspace.x_m, workspace.y_m, workspace.phi_deg]
    free = [j for j in range(3) if box[j][1] > box[j][0]]
    at = np.array([start.x_m, start.y_m, start.phi_deg])
    rows: list[dict] = []

    def placement(u: np.ndarray) -> Placement:
        v = at.copy()
        for k, j in enumerate(free):
            v[j] = box[j][0] + float(np.clip(u[k], 0.0, 1.0)) * (box[j][1] - box[j][0])
        return Placement(float(v[0]), float(v[1]), float(v[2]), start.elbow)

    def objective(u: np.ndarray) -> float:
        row = solver(placement(u).point())
        rows.append({**row, "stage": "refine"})
        T = crossing(row)
        return np.inf if T is None else float(T)

    if not free:
        objective(np.zeros(0))
        return rows
    u0 = np.array([(at[j] - box[j][0]) / (box[j][1] - box[j][0]) for j in free])
    simplex = [u0]
    for k, j in enumerate(free):   # half a grid step along each axis, into the box
        h = step[j] / (box[j][1] - box[j][0]) / 2
        vertex = u0.copy()
        vertex[k] += h if u0[k] + h <= 1.0 else -h
        simplex.append(vertex)
    minimize(objective, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(free),
             options={"initial_simplex": np.array(simplex), "maxfev": max_evals,
                      "xatol": 1e-3, "fatol": 1e-5 * T_start})
    return rows


@dataclass
class PlacementResult:
    grid_rows: list[dict]
    refine_rows: list[dict]
    best: dict        # the best placement's row, verified by DOP853
    paper: dict       # the robot file's configuration's row, verified
    starts: list[Placement]

    @property
    def gain(self) -> float:
        """How much shorter the best placement's crossing is than the paper's."""
        return 1.0 - self.best["T_opt_s"] / self.paper["T_opt_s"]


def find_placement(workspace: Workspace, robot: RobotParameters, settings: SweepSettings,
                   client: Client, counts: tuple[int, int, int] = (3, 3, 3), starts: int = 2,
                   max_evals: int = 30, progress: bool = True) -> PlacementResult:
    """The grid search, then refinement from the `starts` best grid points (in parallel,
    one task each), then the best placement and the paper's verified side by side."""
    params = coarse_grid(workspace, counts)
    rows = search_grid(params, settings, client, progress)
    ranked = sorted((r for r in rows if crossing(r) is not None), key=crossing)
    if not ranked:
        raise_no_placement(rows)
    step = tuple((hi - lo) / max(n - 1, 1) for (lo, hi), n in
                 zip((workspace.x_m, workspace.y_m, workspace.phi_deg), counts))
    begin = [Placement.of(r) for r in ranked[:starts]]
    futures = [client.submit(refine, settings, p, crossing(r), workspace, step, max_evals,
                             pure=False) for p, r in zip(begin, ranked)]
    refined = [row for rows_ in client.gather(futures) for row in rows_]
    found = [r for r in ranked + refined if crossing(r) is not None]
    best = min(found, key=crossing)
    paper = paper_placement(robot)
    checked = run_sweep([Placement.of(best).point(), paper.point()], progress=False,
                        client=client, settings=replace(settings, verify=True), stretch=1)
    return PlacementResult(rows, refined, {**checked[0], "stage": "best"},
                           {**checked[1], "stage": "paper"}, begin)


def raise_no_placement(rows: list[dict]) -> None:
    reasons = sorted({r["message"].split(";")[0] for r in rows if r["status"] != "ok"})
    raise InfeasibleError("no place in the workspace where the insertion can be planned: "
                          + "; ".join(reasons[:3]))


def contact_check(placements: list[Placement], settings: SweepSettings, client: Client,
                  robust: bool = False) -> list[dict]:
    """The contact's verdict at some placements: the rigid optimum's profile driven through
    the compliant contact of every case (`validate_in_contact`, through the sweep's
    --contact); with `robust`, each place's recommended plan too, safe over the task's
    uncertainty set (the sweep's --robust)."""
    return run_sweep([p.point() for p in placements], progress=False, client=client,
                     settings=replace(settings, contact=True, verify=True, robust=robust),
                     stretch=1)
