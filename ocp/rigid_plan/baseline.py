"""The paper's plan (Section 3.2): step responses, the min-curve, the worst case, and the
constant-speed profile with the same crossing time (SPEC §4).

Everything is sampled on one export grid (every `dt_export`, plus the crossing time) and
checked on a grid `refine` times finer, the grid the verification uses too.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from models.scara import ScaraModel
from models.simulation import LoadHistory, Response
from ocp.problem.cases import Case, insertion_depth
from ocp.rigid_plan.profiles import (
    CaseResponse,
    MinCurve,
    constant_speed,
    crossing_check,
    export_grid,
    limited_profile,
    make_admissible,
    min_curve,
    respond,
    step_crossings,
)


@dataclass
class SampledProfile:
    """A profile as exported: samples z(t) on the export grid, linear in between."""

    name: str
    t: np.ndarray
    z: np.ndarray
    crossing: float                  # the time every case has crossed, s
    loads: list[LoadHistory]         # per case, the loads the profile was planned with

    def on(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.t, self.z)


@dataclass
class Baseline:
    cases: list[Case]
    H: float
    step_crossing: list[float]       # t_i: first time the step response's g_i ≥ h_i
    worst: int                       # index of the case with the largest t_i
    curve: MinCurve
    t: np.ndarray                    # export grid
    fine: np.ndarray                 # verification grid
    responses: list[CaseResponse]    # step responses on the fine grid
    min_curve: SampledProfile
    reference: SampledProfile        # the baseline: the min-curve, or under z-axis limits the
                                     # largest admissible insertion below it
    constant_speed: SampledProfile   # same crossing time as the reference
    constant_speed_violation: np.ndarray   # per case, m
    limits: tuple[float, float] = (np.inf, np.inf)   # z-axis v_max, a_max applied

    @property
    def depths(self) -> np.ndarray:
        return np.array([c.depth for c in self.cases])

    def g_fine(self) -> np.ndarray:
        return np.vstack([r.g for r in self.responses])

    def alone(self, i: int) -> Baseline:
        """This baseline as case i's alone (same H and profiles: what a relaxation starts
        from)."""
        return replace(self, cases=[self.cases[i]], responses=[self.responses[i]],
                       step_crossing=[self.step_crossing[i]], worst=0)


def largest_profile(name: str, responses: list[CaseResponse], H: float, dt_export: float,
                    refine: int, loads: list[LoadHistory], model: ScaraModel, extra: float = 0.0
                    ) -> tuple[SampledProfile, MinCurve, np.ndarray, list[CaseResponse]]:
    """The min-curve of given case responses, sampled for export and made admissible under
    linear interpolation; returns it with the responses on the fine grid (which reaches
    `extra` past the crossing): read from their dense output where they reach that far,
    re-simulated where not."""
    curve = min_curve(responses, H)
    t, fine = export_grid([curve.T, *curve.crossings], dt_export, refine)
    if extra > 0.0:
        t, fine = export_grid([curve.T, *curve.crossings, t[-1] + extra], dt_export, refine)
    # load breakpoints join the grid (the simulation restarts there), the same for every case
    breaks = np.concatenate([ld.t for ld in loads])
    fine = np.unique(np.r_[fine, breaks[(breaks > fine[0]) & (breaks < fine[-1])]])
    # cases that share a simulation share its reading on the fine grid
    read: dict[int, Response] = {}
    fine_responses = []
    for r, ld in zip(responses, loads):
        if id(r.response) in read:
            fine_responses.append(CaseResponse(r.case, model, read[id(r.response)]))
            continue
        fine_responses.append(on_grid(r, ld, fine) if fine[-1] <= r.t[-1]
                              else respond(model, r.case, ld, fine))
        read[id(r.response)] = fine_responses[-1].response
    z_fine = curve.sample(fine_responses, fine)
    z = z_fine[np.searchsorted(fine, t)]
    g = np.vstack([r.g for r in fine_responses])
    depths = np.array([r.case.depth for r in responses])
    z = make_admissible(t, z, fine, g, depths, [curve.T, *curve.crossings])
    return SampledProfile(name, t, z, curve.T, loads), curve, fine, fine_responses


def on_grid(r: CaseResponse, loads: LoadHistory, t: np.ndarray) -> CaseResponse:
    """A response read on another grid within its span (`Response.states_at`: the cubic
    Hermite interpolant between its samples, 1e-8 of the wrist mode's amplitude on the
    10 µs grid) instead of integrated again."""
    x = r.response.states_at(t)
    x[0] = r.response.x[0]
    return CaseResponse(r.case, r.model, Response(t=t, x=x, w=loads.at(t[:-1]),
                                                  simulator=r.response.simulator))


def limits_margin(H: float, v_max: float, a_max: float) -> float:
    """A generous bound on how much longer than the min-curve a limited insertion may take:
    twice the time to cover H from rest at the limits."""
    if not (np.isfinite(v_max) or np.isfinite(a_max)):
        return 0.0
    return 2.0 * (np.sqrt(2.0 * H / a_max) + H / v_max)


def limit(profile: SampledProfile, fine: np.ndarray, g: np.ndarray, depths: np.ndarray,
          H: float, v_max: float, a_max: float) -> SampledProfile:
    """A profile made admissible under the z-axis limits (ocp.rigid_plan.profiles.limited_profile)."""
    z, crossing = limited_profile(profile.t, profile.z, fine, g, depths, H, v_max, a_max)
    return SampledProfile(f"{profile.name}_limited", profile.t, z, crossing, profile.loads)


def plan_baseline(model: ScaraModel, cases: list[Case], dt_export: float = 1e-5,
                  refine: int = 10, v_max: float = np.inf, a_max: float = np.inf) -> Baseline:
    """Step responses of every case, the min-curve (under z-axis limits: the largest
    admissible insertion below it) and the constant-speed profile."""
    H = insertion_depth(cases)
    responses, crossings = step_crossings(model, cases, dt_export)
    horizon = responses[0].t[-1]
    loads = [LoadHistory.step(c.load_step, horizon) for c in cases]
    profile, curve, fine, fine_responses = largest_profile(
        "min_curve", responses, H, dt_export, refine, loads, model,
        extra=limits_margin(H, v_max, a_max))
    g = np.vstack([r.g for r in fine_responses])
    depths = np.array([c.depth for c in cases])
    reference = profile
    if np.isfinite(v_max) or np.isfinite(a_max):
        reference = limit(profile, fine, g, depths, H, v_max, a_max)
    T = reference.crossing
    const = SampledProfile("constant_speed", profile.t, constant_speed(profile.t, H, T), T, loads)
    viol, _ = crossing_check(fine, const.on(fine), g, depths)
    return Baseline(cases=cases, H=H, step_crossing=crossings,
                    worst=int(np.argmax(crossings)), curve=curve, t=profile.t, fine=fine,
                    responses=fine_responses, min_curve=profile, reference=reference,
                    constant_speed=const, constant_speed_violation=viol,
                    limits=(v_max, a_max))
