"""Validation of a planned profile under the compliant contact of the whole hole.

The rigid plan assumes the loads sit at their allowable values whether or not the peg presses
on the chamfer (SPEC §3). Here the profile, as exported and continued to the final depth
(`InsertionTask.finish`), drives every case through the contact of `models.contact`, and the
safety rule (`ocp.contact_plan.safety`) judges what the hole really pushes with. An overload
means the virtual-load assumption is unsafe for that profile: a finding to report, not an
error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.contact import SIDES, ContactResponse
from models.errors import SimulationError
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.safety import Verdict
from ocp.contact_plan.strategies import Strategy, stop_and_cross_strategy
from ocp.rigid_plan.baseline import SampledProfile


@dataclass
class ContactValidation:
    profile: str
    strategy: Strategy                 # the profile continued to the final depth
    responses: list[ContactResponse]
    verdict: Verdict

    @property
    def peak_ratio(self) -> np.ndarray:
        """Per case, the largest load / allowable for ever after first contact: simulated
        until in the hole, the energy bound after (the safety rule's)."""
        return self.verdict.peaks

    @property
    def worst(self) -> int:
        return int(np.argmax(self.peak_ratio))

    @property
    def safe(self) -> bool:
        return self.verdict.safe

    def per_case(self) -> dict:
        """Plain numbers per case for summary.yaml."""
        out = {}
        for r, v in zip(self.responses, self.verdict.cases):
            peak = r.peak_load
            out[r.case.name] = {
                "peak_load": {"Fx_N": float(peak[0]), "Fy_N": float(peak[1]),
                              "tau_z_Nm": float(peak[2])},
                "peak_ratio": float(max(v.peak_ratio, v.bound.ratio)),
                "simulated_peak_ratio_until_in_hole": v.peak_ratio,
                "simulated_peak_ratio_by_mode": r.peak_ratio_by_mode(),
                "peak_load_name": v.peak_load,
                "peak_time_s": v.peak_time,
                "later_simulated_peak_ratio": v.later_peak_ratio,
                "peak_vertical_reaction_N": r.peak_reaction,
                "peak_normal_N": {side: float(n) for side, n in zip(SIDES, r.peak_normal)},
                "far_side_peak_normal_N": r.far_side_peak,
                "overshoot_past_alignment": r.overshoot(),
                "overshoot_past_alignment_in_hole": r.overshoot(in_hole=True),
                "max_wall_penetration_m": r.wall_penetration,
                "in_hole_s": None if np.isnan(r.in_hole) else float(r.in_hole),
                "later_bound_ratio": v.bound.ratio,
                "verdict": v.status,
            }
        return out

    def finding(self, virtual_loads: bool = True) -> str:
        """One plain sentence on the profile under the safety rule; `virtual_loads`: the
        profile was planned under the virtual-load assumption."""
        law = self.responses[0].limits
        if self.safe:
            w = self.verdict.worst
            return (f"{self.profile}: safe in the whole hole ({law.mode} limits): largest load "
                    f"{w.peak_ratio:.2f} of the allowable (case {w.case}), every later load "
                    f"at most {max(c.bound.ratio for c in self.verdict.cases):.2f}")
        over = [f"{c.case} {max(c.peak_ratio, c.bound.ratio):.2f}x" for c in self.verdict.cases
                if c.peak_ratio > 1]
        if not over:
            return f"{self.profile}: NOT ASSESSED as safe: {self.verdict.reason}"
        return (f"{self.profile}: UNSAFE in the whole hole: the contact load exceeds the "
                f"allowable in {len(over)} of {len(self.responses)} cases ({', '.join(over)})"
                + ("; the virtual-load assumption does not hold for it" if virtual_loads else ""))


def validate_in_contact(task: InsertionTask, profile: SampledProfile) -> ContactValidation:
    """Every case driven by the exported profile (from rest at first contact, continued to
    the final depth) through the contact of the whole hole, judged by the safety rule."""
    s = stop_and_cross_strategy(task, profile)
    try:
        return ContactValidation(profile.name, s, task.responses(s.t, s.z),
                                 task.verdict(s.t, s.z))
    except SimulationError as exc:
        # the case is named below; which profile failed is known only here
        raise SimulationError(f"validating profile {profile.name!r} in the whole hole: "
                              f"{exc}") from None


def simulate_together(task: InsertionTask, profiles: list[SampledProfile]) -> None:
    """The profiles' simulations for `validate_in_contact`, every profile's cases sharing
    the processes at once (kept by the task)."""
    strategies = [stop_and_cross_strategy(task, p) for p in profiles]
    task.simulate_all([(s.t, s.z) for s in strategies], [p.name for p in profiles],
                      "validating profile {!r} in the whole hole")
