"""Whole insertion strategies: an approach stage down to first contact, the chamfer crossing,
and the travel in the hole down to the insertion depth (Section 4 of the paper, and beyond).

The time origin of a strategy's contact profile is first contact (z = 0, the robot at rest
and unloaded, since nothing touches it before); the approach before it is a rigid z-axis move
that only adds time and sets the speed at first contact. The cycle time is the approach plus
the insertion, to the final depth at rest. Every strategy is judged by the same safety rule
(`ocp.contact_plan.safety`) through `InsertionTask`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np
from scipy.optimize import brentq

from models.contact_stepper import ROWS, row_names
from models.errors import InfeasibleError
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import (
    approach_time,
    arrive_at_speed_time,
    rest_to_rest_move,
    rest_to_rest_time,
)
from ocp.contact_plan.safety import Verdict
from ocp.rigid_plan.baseline import SampledProfile
from ocp.rigid_plan.profiles import insertion_below


@dataclass
class Strategy:
    name: str
    t: np.ndarray              # from first contact to the end of the insertion, s
    z: np.ndarray              # insertion, m (z = 0 at first contact), ends at rest
    contact_speed: float       # ż at first contact, m/s
    approach_s: float          # time from the start height to first contact
    crossing_s: float          # time from first contact to the chamfer's end

    @property
    def insertion_s(self) -> float:
        """From first contact to the end of the insertion."""
        return float(self.t[-1])

    @property
    def cycle_s(self) -> float:
        return self.approach_s + self.insertion_s


def strategy(task: InsertionTask, name: str, t: np.ndarray, z: np.ndarray,
             contact_speed: float, approach_s: float) -> Strategy:
    """A strategy from its profile through the chamfer, continued to the final depth."""
    t, z = task.finish(np.asarray(t, float), np.asarray(z, float))
    return Strategy(name, t, z, contact_speed, approach_s, task.crossing_time(t, z))


def constant_speed_strategy(task: InsertionTask, speed: float, samples: int = 20) -> Strategy:
    """The conventional insertion: one programmed speed for the approach and the chamfer.
    (A straight line needs few samples; the loads are still read every REPORT_DT.)"""
    T = max(task.chamfer_end / speed, 1e-6)   # a chamfer phase of at least 1 µs
    t = np.linspace(0.0, T, samples + 1)
    return strategy(task, f"constant {speed * 1e3:.4g} mm/s", t, speed * t, speed,
                    arrive_at_speed_time(task.height, speed, task.a_max))


def stop_and_cross_strategy(task: InsertionTask, profile: SampledProfile) -> Strategy:
    """The paper's varying-speed insertion: full speed for the approach, a stop at first
    contact, then the crossing profile from rest."""
    return strategy(task, f"full-speed approach, stop, {profile.name}", profile.t, profile.z,
                    0.0, rest_to_rest_time(task.height, task.v_max, task.a_max))


def slowed(task: InsertionTask, s: Strategy, factor: float) -> Strategy:
    """The strategy's crossing played `factor` (≥ 1) times slower: z(t / factor) from first
    contact to its chamfer's end, met at ż / factor; where `task`'s chamfer ends deeper (a
    task with deeper cases), the crossing stretched to it in depth and time alike (the same
    speeds, for longer); then the task's move to the final depth; the approach recomputed
    for the slower contact speed."""
    k = int(np.searchsorted(s.t, s.crossing_s, side="right"))
    t, z = s.t[:k] * factor, s.z[:k]
    if 0.0 < z[-1] < task.chamfer_end:
        stretch = task.chamfer_end / z[-1]
        t, z = t * stretch, z * stretch
    v_c = s.contact_speed / factor
    name = s.name if factor == 1.0 else f"{s.name} slowed {factor:.4g}x"
    return strategy(task, name, t, z, v_c,
                    float(approach_time(v_c, task.height, task.v_max, task.a_max)))


def untouched_strategy(task: InsertionTask, dt: float = 1e-4) -> Strategy:
    """Where no case touches the chamfer or a wall (each fits the hole: h_c ≤ 0), the z
    axis's own fastest move from rest at the approach height to rest at the final depth; its
    profile from the instant it passes first contact (z = 0)."""
    t, z, at, v_c = rest_to_rest_move(task.height + task.final_depth, task.height, task.v_max,
                                      task.a_max, dt)
    keep = t >= at
    return Strategy("the z axis's fastest move (nothing touches)", t[keep] - at,
                    z[keep] - task.height, v_c, at, 0.0)


def verdict(task: InsertionTask, s: Strategy) -> Verdict:
    return task.verdict(s.t, s.z)


def first_unsafe(peak: Callable[[float], float], start: float, factor: float,
                 limit: float, most: int = 40) -> tuple[float, float | None]:
    """Walk x = start, start·factor, … until peak(x) > limit: the last safe x and the first
    unsafe one; (the last x, None) if every x within `most` steps is safe. InfeasibleError
    if none is safe within `most`."""
    x, last_safe = start, None
    for _ in range(most):
        if peak(x) <= limit:
            last_safe = x
        elif last_safe is not None:
            return last_safe, x
        x *= factor
    if last_safe is None:
        raise InfeasibleError(f"no safe value from {start:g} to {x / factor:g}")
    return last_safe, None


def safe_side(peak: Callable[[float], float], root: float, fallback: float, step: float,
              tries: int = 3) -> float:
    """Brent's root lies within its tolerance of peak = 1, on either side: step it towards
    safety (× `step`) until peak ≤ 1, else the bracket's safe end."""
    x = root
    for _ in range(tries):
        if peak(x) <= 1.0:
            return x
        x *= step
    return fallback


SLOWEST_STEPS = 6   # below the lattice's start, ÷1.5 this many times before giving up


def edge_of_safety(peak: Callable[[float], float], start: float, rtol: float, what: str,
                   top: float | None = None,
                   binding: Callable[[float], str] | None = None,
                   slowest_steps: int = SLOWEST_STEPS) -> float:
    """The edge of safety (peak ≤ 1 below it, where peak grows with the speed). On the
    lattice start·1.5^j up to a finite `top` (default: `start` alone), bisected for two
    neighbours, the slower safe, the faster unsafe: a few speeds, mostly fast ones, short
    simulations (where peak grows with the speed, a walk up from `start` finds the same two;
    where it does not at the lattice's scale, bisection may stop at a faster pair, and the
    answer is still only what the rule verifies). Both ends are answers: if the lattice and
    a finite `top` itself are safe, the edge is `top` (the whole family is safe); with no
    finite top, ×1.5 steps up from the lattice until one is unsafe (or the last safe one
    tried). If no lattice point is safe, ÷1.5 steps down from `start` until one is. Then
    Brent's method on that bracket, stepped to its safe side. InfeasibleError if no speed
    down to start / 1.5^slowest_steps is safe: it names that speed and, with `binding`,
    what binds there (`binding(v)`: the case and load)."""
    lattice = [start]
    while top is not None and np.isfinite(top) and lattice[-1] * 1.5 <= top:
        lattice.append(lattice[-1] * 1.5)   # by products: the walk up's very numbers
    safe, unsafe = -1, len(lattice)         # indices known safe and unsafe (none yet)
    while unsafe - safe > 1:
        mid = (safe + unsafe) // 2
        if peak(lattice[mid]) <= 1.0:
            safe = mid
        else:
            unsafe = mid
    if unsafe == len(lattice):
        if top is not None and np.isfinite(top):
            if top == lattice[-1] or peak(top) <= 1.0:
                return float(top)           # the whole family up to its top is safe
            lo, hi = lattice[-1], float(top)
        else:
            lo, hi = first_unsafe(peak, lattice[-1], 1.5, 1.0)
            if hi is None:
                return lo                   # every speed tried is safe
    elif safe >= 0:
        lo, hi = lattice[safe], lattice[unsafe]
    else:
        x = start
        for _ in range(slowest_steps):
            x /= 1.5
            if peak(x) <= 1.0:
                break
        else:
            why = f" ({binding(x)})" if binding is not None else ""
            raise InfeasibleError(f"even {x * 1e3:.3g} mm/s {what} overloads the parts{why}, "
                                  "the slowest speed tried: the allowable loads cannot be met")
        lo, hi = x, 1.5 * x
    root = brentq(lambda v: peak(v) - 1.0, lo, hi, rtol=rtol)
    return safe_side(peak, root, lo, 1.0 - 2 * rtol)


def stepper_loads(stepper, task: InsertionTask, s: Strategy) -> tuple[np.ndarray, np.ndarray]:
    """The safety rule's numbers by the compiled fixed-step simulator: per case and load row
    (`models.contact_stepper.row_names`) the simulated largest ratio until every case is in
    the hole, and per case how far the energy then lies toward what the walls allow
    (`SafetyRule.energy_ratio`). Zero where nothing touches (every case in the hole at
    first contact). The cases' simulations are remembered (the same speeds are asked again
    when a case is added)."""
    if s.crossing_s <= 0.0:
        return np.zeros((len(task.cases), ROWS)), np.zeros(len(task.cases))
    rows, energies = stepper.row_peaks(lambda t: np.interp(t, s.t, s.z), s.crossing_s,
                                       remember=True)
    return rows, np.array([task.rule.energy_ratio(c, E) for c, E in zip(task.cases, energies)])


def stepper_peak(stepper, task: InsertionTask, s: Strategy) -> float:
    """The safety rule's largest ratio by the compiled fixed-step simulator (`stepper_loads`)."""
    rows, later = stepper_loads(stepper, task, s)
    return float(max(rows.max(), later.max()))


def stepper_binding(stepper, task: InsertionTask, s: Strategy) -> str:
    """Which case and load reach the largest ratio under the strategy, by the stepper."""
    rows, later = stepper_loads(stepper, task, s)
    i, j = np.unravel_index(int(np.argmax(rows)), rows.shape)
    k = int(np.argmax(later))
    if later[k] > rows[i, j]:
        rest = task.rule.bound_problem(task.cases[k]).rest_ratio()
        if rest > 1.0:
            return (f"case {task.cases[k].name}: at rest in the hole the peg presses a wall "
                    f"with {rest:.3g} of the allowable")
        return (f"case {task.cases[k].name}: the energy left in the hole allows "
                f"{later[k]:.3g} of the allowable later")
    return (f"case {task.cases[i].name}: {row_names(task.limits.mode)[j]} at "
            f"{rows[i, j]:.3g} of the allowable")


def verdict_binding(v: Verdict) -> str:
    """Which case and load reach the largest ratio in a verdict of the rule."""
    w = v.worst
    if w.bound.ratio > w.peak_ratio:
        return (f"case {w.case}: the energy left in the hole allows {w.bound.ratio:.3g} of "
                "the allowable later")
    return f"case {w.case}: {w.peak_load} at {w.peak_ratio:.3g} of the allowable"


def verified_edge(strategy: Callable[[float], Strategy], v: float,
                  judge: Callable[[Strategy], Verdict], step: float, tries: int = 5,
                  slowest: float = 0.0) -> float:
    """A speed found with the fast simulator, stepped down until the safety rule finds it
    safe: by `step`, or where the rule's worst ratio r lies further above 1, by 0.99 / r (the
    loads grow about linearly with the speed), at most halved a step, and not below
    `slowest`. InfeasibleError if it never does within `tries`."""
    tried = None
    for _ in range(tries):
        if v < slowest:
            break
        found = judge(strategy(v))
        if found.safe:
            return v
        tried = (v, found)
        ratio = float(found.peaks.max())
        v *= max(min(step, 0.99 / ratio), 0.5) if np.isfinite(ratio) and ratio > 1.0 else step
    if tried is None:
        raise InfeasibleError(f"no speed to verify at or above {slowest * 1e3:.3g} mm/s")
    raise InfeasibleError(f"even {tried[0] * 1e3:.4g} mm/s, the slowest verified, overloads "
                          f"the parts in the exact simulation ({verdict_binding(tried[1])})")


def stepper_edge(strategy: Callable[[float], Strategy], task: InsertionTask, start: float,
                 rtol: float, what: str, stepper, top: float | None = None) -> float:
    """The edge of safety of a family of strategies indexed by a speed (`edge_of_safety`) on
    the compiled fixed-step simulator's peaks: one core's work, before any exact check."""
    # cached: the walk, Brent's method and the step to the safe side ask some speeds twice
    return edge_of_safety(cache(lambda v: stepper_peak(stepper, task, strategy(v))), start,
                          rtol, what, top,
                          lambda v: stepper_binding(stepper, task, strategy(v)))


def largest_safe(strategy: Callable[[float], Strategy], task: InsertionTask, start: float,
                 rtol: float, what: str, stepper=None, edge: float | None = None,
                 top: float | None = None) -> tuple[float, Strategy]:
    """The edge of safety of a family of strategies indexed by a speed (`edge_of_safety`),
    searched on the exact simulation's peaks, or on the `stepper`'s (`stepper_edge`), or
    given (`edge`, found by `stepper_edge`, perhaps in another process); either way the answer
    is then stepped down until the safety rule finds it safe. Returns the speed and its
    strategy."""
    make = cache(strategy)      # the answer's strategy is the one its last check made

    def exact_edge(below: float | None, slowest_steps: int = SLOWEST_STEPS) -> float:
        return edge_of_safety(cache(lambda v: float(verdict(task, make(v)).peaks.max())),
                              start, rtol, what, below,
                              lambda v: verdict_binding(verdict(task, make(v))), slowest_steps)

    if edge is None and stepper is not None:
        edge = stepper_edge(make, task, start, rtol, what, stepper, top)
    elif edge is None:
        edge = exact_edge(top)
    slowest = start / 1.5**SLOWEST_STEPS       # the searches' slowest speed
    try:
        v = verified_edge(make, edge, lambda s: verdict(task, s), 1.0 - 2 * rtol,
                          slowest=slowest)
    except InfeasibleError:
        # the fast simulator's edge lies far on the unsafe side (its friction changes sign
        # over a wider sliding speed than the rule's law, `models.contact.V_SLIP`): the edge
        # is searched again on the rule's own numbers, below it and down to `start` (with
        # friction a slower crossing is not safer, and the exact simulation of a slower one
        # costs seconds and gigabytes)
        v = verified_edge(make, exact_edge(min(edge, top if top is not None else edge), 0),
                          lambda s: verdict(task, s), 1.0 - 2 * rtol, slowest=slowest)
    return v, make(v)


def constant_speeds(task: InsertionTask) -> Callable[[float], Strategy]:
    """The family of constant-speed insertions, indexed by their speed."""
    return lambda v: constant_speed_strategy(task, v)


def largest_safe_speed(task: InsertionTask, start: float = 1e-4, rtol: float = 1e-2,
                       stepper=None, edge: float | None = None) -> Strategy:
    """The constant-speed insertion at the largest speed below which every speed keeps every
    case's contact load within the allowable: two neighbours of the lattice start·1.5^j up
    to v_max, the slower safe, the faster not (`edge_of_safety`), then Brent's method on
    them, then stepped down until the rule finds it safe. With
    a `stepper` (`models.contact_stepper.ContactStepper`) the search runs on it; `edge`: its
    answer found already (`stepper_edge` on `constant_speeds`)."""
    return largest_safe(constant_speeds(task), task, start, rtol, "at constant speed", stepper,
                        edge, task.v_max)[1]


def speed_edge(task: InsertionTask, stepper, start: float = 1e-4, rtol: float = 1e-2) -> float:
    """`largest_safe_speed`'s search on the stepper alone: its `edge`."""
    return stepper_edge(constant_speeds(task), task, start, rtol, "at constant speed", stepper,
                        task.v_max)


def speed_capped(profile: SampledProfile, v_cap: float, a_max: float, H: float,
                 samples: int = 1200) -> SampledProfile:
    """The largest insertion below the profile (held at H after it) whose speed stays within
    v_cap and acceleration within a_max (`insertion_below`), up to its crossing."""
    t = _capped_grid(profile.crossing, v_cap, H, samples)
    z = capped_insertion(np.asarray(profile.t, float).tobytes(),
                       np.asarray(profile.z, float).tobytes(), profile.crossing, v_cap, a_max,
                       H, samples)
    if z is None:
        raise InfeasibleError(f"{profile.name}: no insertion below it within {v_cap:g} m/s")
    k = int(np.flatnonzero(z >= H * (1.0 - 1e-12))[0])
    return SampledProfile(f"{profile.name} at most {v_cap * 1e3:.3g} mm/s", t[:k + 1],
                          np.minimum(z[:k + 1], H), float(t[k]), profile.loads)


def _capped_grid(crossing: float, v_cap: float, H: float, samples: int) -> np.ndarray:
    return np.linspace(0.0, 1.3 * max(crossing, H / v_cap), samples + 1)


@lru_cache(maxsize=256)
def capped_insertion(t: bytes, z: bytes, crossing: float, v_cap: float, a_max: float,
                     H: float, samples: int) -> np.ndarray | None:
    """`speed_capped`'s LP on the profile's samples (as bytes, to be a key): the dearest part
    of a capped strategy (60 ms), asked again for the same caps by each round of an exchange
    (the edge's walk takes the same speeds every time). Read-only."""
    t_profile, z_profile = np.frombuffer(t), np.frombuffer(z)
    grid = _capped_grid(crossing, v_cap, H, samples)
    cap = np.where(grid <= t_profile[-1], np.interp(grid, t_profile, z_profile), H)
    found = insertion_below(grid, cap, H, v_cap, a_max)
    if found is None:
        return None
    found[0].setflags(write=False)
    return found[0]


def capped_speeds(task: InsertionTask, profile: SampledProfile, H: float
                  ) -> Callable[[float], Strategy]:
    """The paper's strategy with its crossing profile's speed capped, indexed by the cap:
    full-speed approach, stop at first contact, the capped profile from rest; a cap at or
    above the profile's largest speed leaves the profile as published."""
    top = fastest(profile)
    return lambda v: stop_and_cross_strategy(
        task, profile if v >= top else speed_capped(profile, v, task.a_max, H))


def fastest(profile: SampledProfile) -> float:
    """The profile's largest speed: a cap above it leaves the profile as it is, m/s."""
    return float(np.max(np.diff(profile.z) / np.diff(profile.t)))


def _capped_what(profile: SampledProfile) -> str:
    return f"with {profile.name} capped"


def largest_safe_cap(task: InsertionTask, profile: SampledProfile, H: float,
                     start: float = 1e-4, rtol: float = 1e-2, stepper=None,
                     edge: float | None = None) -> tuple[Strategy, float]:
    """The paper's strategy made safe under the compliant contact: full-speed approach,
    stop at first contact, and the crossing profile with its speed capped at the largest
    value (`edge_of_safety` on the lattice start·1.5^j up to the profile's largest speed,
    then Brent's method) below which every case stays within its allowable load; and that
    cap, m/s: inf where the profile as published is safe (no cap). `stepper`, `edge`: as for
    `largest_safe_speed` (`stepper_edge` on `capped_speeds`)."""
    top = fastest(profile)
    v, s = largest_safe(capped_speeds(task, profile, H), task, start, rtol,
                        _capped_what(profile), stepper, edge, top)
    return s, (np.inf if v >= top else v)


def cap_edge(task: InsertionTask, profile: SampledProfile, H: float, stepper,
             start: float = 1e-4, rtol: float = 1e-2) -> float:
    """`largest_safe_cap`'s search on the stepper alone: its `edge`."""
    return stepper_edge(capped_speeds(task, profile, H), task, start, rtol, _capped_what(profile),
                        stepper, fastest(profile))
