"""What the studies share in writing their results: figures, tables and CSV files that more
than one command produces."""

from __future__ import annotations

import csv
import multiprocessing
import shutil
import tempfile
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from types import ModuleType

    from models.contact import ContactResponse
    from ocp.contact_plan.comparison import StrategyComparison
    from ocp.contact_plan.robustness import ContactSearch
    from ocp.contact_plan.strategies import Strategy
    from ocp.problem.misalignments import MisalignmentBox
    from ocp.rigid_plan.baseline import Baseline


def pyplot() -> ModuleType:
    """matplotlib's pyplot on the file-only Agg backend, imported when the first figure is
    drawn: loaded at start-up it was a third of a second of every command, figures or not."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


Figure = tuple[Callable[..., None], str, tuple, dict]   # (plot, file name, args, kwargs)


@contextmanager
def drawn_aside(figures: list[Figure]) -> Iterator[Callable[[Path], list[str]]]:
    """The figures drawn in a forked process while the command goes on: matplotlib's import
    and the drawing are seconds of work on one core, beside simulations that leave the other
    idle in places. Yields `collect(out)`, which waits for them, moves them into `out` and
    returns their names (a figure that failed raises there, with its error). A process still
    drawing when the block ends (a failure elsewhere) is stopped and its files removed: only
    `collect` puts any into an output."""
    scratch = Path(tempfile.mkdtemp(prefix="figures-"))
    process = None
    if figures:
        process = multiprocessing.get_context("fork").Process(
            target=_draw, args=(figures, scratch), daemon=True)
        process.start()

    def collect(out: Path) -> list[str]:
        if process is None:
            return []
        process.join()
        if process.exitcode != 0:
            failed = scratch / "error.txt"
            reason = failed.read_text().strip() if failed.exists() else \
                f"the drawing process ended with status {process.exitcode}"
            raise RuntimeError(f"figures: {reason}")
        names = [name for _, name, _, _ in figures]
        for name in names:
            shutil.move(str(scratch / name), str(Path(out) / name))
        return names

    try:
        yield collect
    finally:
        if process is not None and process.is_alive():
            process.terminate()
            process.join()
        shutil.rmtree(scratch, ignore_errors=True)


def _draw(figures: list[Figure], scratch: Path) -> None:
    name = "before the first figure"
    try:
        for plot, name, args, kwargs in figures:
            plot(scratch / name, *args, **kwargs)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        lines = traceback.format_exception_only(type(exc), exc)
        (scratch / "error.txt").write_text(f"{name}: {''.join(lines).strip()}")
        raise SystemExit(1) from None


def plot_allowable(path: Path, b: Baseline, profiles: dict[str, np.ndarray] | None = None,
                   title: str = "Allowable insertion of the misalignment cases (Fig. 12)") -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5.5))
    t_ms = b.fine * 1e3
    for i, (c, r) in enumerate(zip(b.cases, b.responses)):
        g = np.where(b.fine <= b.curve.crossings[i], r.g, np.nan)
        style = {"lw": 2.5} if i == b.worst else {"lw": 1.0, "alpha": 0.8}
        line, = ax.plot(t_ms, g * 1e6, label=f"{c.name}: {c.label}"
                        + (" (worst)" if i == b.worst else ""), **style)
        ax.plot(b.curve.crossings[i] * 1e3, c.depth * 1e6, "o", color=line.get_color(), ms=4)
    for name, z in (profiles or {"min-curve": b.min_curve.z}).items():
        ax.plot(b.t * 1e3, z * 1e6, "k--" if "min" in name else "-", lw=1.3, label=name)
    ax.axhline(b.H * 1e6, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("t [ms]")
    ax.set_ylabel("insertion Δz [µm]")
    ax.set_xlim(0, b.curve.T * 1e3 * 1.05)
    ax.set_ylim(0, b.H * 1e6 * 1.08)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_cycle_profiles(path: Path, strategies: list[Strategy]) -> None:
    plt = pyplot()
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


def plot_cycle_loads(path: Path, runs: list[tuple[Strategy, list[ContactResponse]]]) -> None:
    n = len(runs[0][1])
    cols = 4
    rows = int(np.ceil(n / cols))
    plt = pyplot()
    fig, axes = plt.subplots(rows, cols, figsize=(12, 3 * rows), squeeze=False)
    for i in range(n):
        ax = axes[i // cols][i % cols]
        for s, responses in runs:
            r = responses[i]
            ax.plot(r.t * 1e3, r.load_ratio, lw=0.8, label=s.name)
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
    fig.suptitle("Largest contact load / allowable per case, over the insertion and the settle "
                 "horizon (limit dashed; clipped at 3)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_cycle_profiles(path: Path, strategies: list[Strategy]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["strategy", "t_s", "z_m"])
        for s in strategies:
            w.writerows([s.name, f"{t:.9e}", f"{z:.9e}"] for t, z in zip(s.t, s.z))


def write_strategies(path: Path, rows: list[dict]) -> None:
    names = list(rows[0]["peak_ratio"])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["strategy", "kind", "cycle_s", "approach_s", "crossing_s", "insertion_s",
                    "contact_speed_m_s", "worst_ratio", "verdict"]
                   + [f"peak_ratio_{n}" for n in names]
                   + [f"later_bound_ratio_{n}" for n in names])
        for r in rows:
            w.writerow([r["strategy"], r["kind"], r["cycle_s"], r["approach_s"], r["crossing_s"],
                        r["insertion_s"], r["contact_speed_m_s"], r["worst_ratio"],
                        r["verdict"]]
                       + [r["peak_ratio"][n] for n in names]
                       + [r["later_bound_ratio"][n] for n in names])


def write_cycle_outputs(out: Path, comparison: StrategyComparison,
                        figures: bool = True) -> list[str]:
    """strategies.csv, cycle_profiles.csv and (with `figures`) the two figures; their names."""
    strategies = comparison.strategies
    write_strategies(out / "strategies.csv", comparison.summary["strategies"])
    write_cycle_profiles(out / "cycle_profiles.csv", strategies)
    if not figures:
        return ["strategies.csv", "cycle_profiles.csv"]
    drawn = cycle_figures(comparison)
    for plot, name, args, kwargs in drawn:
        plot(out / name, *args, **kwargs)
    return ["strategies.csv", "cycle_profiles.csv", *(name for _, name, _, _ in drawn)]


def cycle_figures(comparison: StrategyComparison) -> list[Figure]:
    """The cycle's two figures, to draw (here, or aside: `drawn_aside`)."""
    return [(plot_cycle_profiles, "fig_cycle_profiles.png", (comparison.strategies,), {}),
            (plot_cycle_loads, "fig_cycle_loads.png", (comparison.responses(),), {})]


def start_line(r: dict) -> str:
    """One start of the contact optimum: its cycle and verdict, or why it failed."""
    if r["cycle_s"] is None:
        return f"{r['start']}: {r['status']}"
    shared = "" if r.get("refined_with", r["start"]) == r["start"] else \
        f", refined with {r['refined_with']}"
    return f"{r['start']}: {r['cycle_s'] * 1e3:.2f} ms ({r['verdict']}{shared})"


def print_cycle_table(section: dict) -> None:
    rows = section["strategies"]
    names = list(rows[0]["peak_ratio"])
    print(f"{'strategy':52} {'cycle ms':>9} {'cross ms':>9} {'v_c mm/s':>9} "
          + " ".join(f"{n:>5}" for n in names) + "  later  verdict")
    for r in rows:
        print(f"{r['strategy'][:52]:52} {r['cycle_s'] * 1e3:9.3f} {r['crossing_s'] * 1e3:9.3f} "
              f"{r['contact_speed_m_s'] * 1e3:9.3f} "
              + " ".join(f"{r['peak_ratio'][n]:5.2f}" for n in names)
              + f"  {max(r['later_bound_ratio'].values()):5.2f}  {r['verdict']}")
    print("peak contact load / allowable per case until every case is below the chamfer, and "
          "the largest bound on every later load ('later'), from the exact simulation; rule: "
          f"{section['assumptions']['safety_rule']}")
    opt = section["contact_optimum"]
    if "not_needed" in opt:
        print(f"contact optimum: not needed: {opt['not_needed']}")
        return
    print(f"contact optimum: {opt['method']}; {opt['solve_s']:.1f} s; starts: "
          + "; ".join(map(start_line, opt["starts"]))
          + f"; spread of the verified answers {opt['spread_of_verified_answers']:.2%}")
    ref = opt.get("reference")
    if ref:
        print(f"reference: the slowest case alone ({ref['slowest']}) needs "
              f"{ref['slowest_cycle_s'] * 1e3:.2f} ms; the plan for all cases takes "
              f"{ref['ratio']:.3f} times that ({ref['what']})")
    print(f"the contact optimum saves {section['saving_vs_paper_made_safe']:.1%} of the paper's "
          f"cycle made safe and {section['saving_vs_best_safe_heuristic']:.1%} of the best safe "
          "heuristic's")


def write_samples(path: Path, found: ContactSearch) -> None:
    s = found.samples
    with path.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["dx_m", "dy_m", "dtheta_rad", *(f"peak {r}" for r in found.rows),
                      "energy_J", "later_bound_ratio", "ratio"])
        for k in range(len(s.points)):
            out.writerow([f"{v:.9g}" for v in (*s.points[k], *s.rows[k], s.energy[k],
                                                 s.bound[k], s.ratio[k])])


def plot_map(path: Path, found: ContactSearch, box: MisalignmentBox, marks: np.ndarray,
             names: list[str]) -> None:
    """The sampled ratio over (dx, dy) in three slabs of dθz, the task's cases marked."""
    plt = pyplot()
    s = found.samples
    edges = np.linspace(box.lower[2], box.upper[2], 4)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), sharey=True)
    vmax = max(1.0, float(s.ratio.max()))
    for j, ax in enumerate(axes):
        pick = (s.points[:, 2] >= edges[j]) & (s.points[:, 2] <= edges[j + 1])
        sc = ax.scatter(s.points[pick, 0] * 1e6, s.points[pick, 1] * 1e6, c=s.ratio[pick],
                        vmin=0.0, vmax=vmax, cmap="viridis", s=30)
        over = pick & (s.ratio > 1.0)
        ax.scatter(s.points[over, 0] * 1e6, s.points[over, 1] * 1e6, facecolors="none",
                   edgecolors="red", s=80, label="> allowable")
        inside = (marks[:, 2] >= edges[j]) & (marks[:, 2] <= edges[j + 1])
        for m, n in zip(marks[inside], np.array(names)[inside]):
            ax.plot(m[0] * 1e6, m[1] * 1e6, "k+", ms=10)
            ax.annotate(n, (m[0] * 1e6, m[1] * 1e6), textcoords="offset points", xytext=(4, 4))
        w = found.worst.points[0]
        if edges[j] <= w[2] <= edges[j + 1]:
            ax.plot(w[0] * 1e6, w[1] * 1e6, "r*", ms=14, label="worst found")
        ax.set_title(f"dθz in [{edges[j] * 1e3:.3f}, {edges[j + 1] * 1e3:.3f}] mrad")
        ax.set_xlabel("dx [µm]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("dy [µm]")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.colorbar(sc, ax=axes, label="peak load / allowable (safety rule)")
    fig.suptitle(f"{found.plan}: the misalignment box in the compliant contact", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_histogram(path: Path, found: ContactSearch) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.hist(found.samples.ratio, bins=30, color="0.6")
    for n, r in zip(found.case_names, found.cases.ratio):
        ax.axvline(r, color="tab:blue", lw=0.8)
        ax.annotate(n, (r, ax.get_ylim()[1] * 0.95), ha="center", fontsize=8)
    ax.axvline(1.0, color="red", ls="--", label="allowable")
    ax.set_xlabel("peak load / allowable (safety rule)")
    ax.set_ylabel("samples")
    ax.set_title(f"{found.plan}\n{len(found.samples.ratio)} Sobol points, the task's cases marked",
                 fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
