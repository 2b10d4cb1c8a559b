"""The insertion as the contact plans see it: the robot, the cases in the whole hole, what the
parts may take, the approach and the depth to reach, the z axis's limits, and the one safety
rule with its exact simulation (run once per profile).

A strategy's profile runs from first contact (z = 0, the robot at rest) through the chamfer
to the end of the insertion: z = the deepest case's chamfer end h_c + L, at rest. Below the
chamfer the lateral loads do not depend on how z travels (`moves.in_hole_move`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.contact import (
    CONTACT_METHOD,
    CONTACT_RELTOL,
    ContactLaw,
    ContactResponse,
    LoadLimits,
    simulate_contacts,
)
from models.errors import SimulationError
from models.processes import process_count
from models.scara import ScaraModel
from ocp.contact_plan.moves import in_hole_move
from ocp.contact_plan.safety import SafetyRule, Verdict
from ocp.problem.cases import Case
from ocp.problem.task import Task, contact_law, load_limits

REPORT_DT = 2e-6   # s: loads are read this often (≥ 700 a period of the 709 Hz wrist mode)
LATER_REPORT_DT = 1e-5   # s: and this often once every case is in the hole, where the rule
                         # rests on the energy bound and the simulated peaks are a check of it


@dataclass
class InsertionTask:
    model: ScaraModel
    cases: list[Case]
    law: ContactLaw
    limits: LoadLimits
    height: float          # start of the approach above first contact, m
    insertion_depth: float  # L below the chamfer's lower edge, m
    v_max: float           # the z axis's limits
    a_max: float
    workers: int = 1       # processes the exact simulation's cases share
    reltol: float = CONTACT_RELTOL    # the exact simulation's tolerance and method: another
    method: str = CONTACT_METHOD      # pair judges a plan a second time
    rule: SafetyRule = field(init=False)
    _simulated: dict = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.rule = SafetyRule(self.model, self.cases, self.law, self.limits)

    @classmethod
    def of(cls, model: ScaraModel, task: Task, cases: list[Case],
           height: float | None = None) -> InsertionTask:
        robot = model.robot
        return cls(model, cases, contact_law(task), load_limits(task),
                   task.approach_height if height is None else height, task.insertion_depth,
                   robot.v_max, robot.a_max, process_count())

    @property
    def chamfer_end(self) -> float:
        """The deepest case's chamfer end h_c: every case is in the hole below it, m (0 if
        every case fits the hole without touching the chamfer)."""
        return max(0.0, *(c.chamfer_end for c in self.cases))

    @property
    def touching(self) -> list[Case]:
        """The cases that touch the chamfer (h_c > 0); the others fit the hole as they come."""
        return [c for c in self.cases if c.chamfer_end > 0.0]

    def overloaded_at_rest(self) -> list[tuple[Case, float]]:
        """The cases whose parts, at rest in the hole (the hand deflected until the peg rests
        on the walls), already press a wall or turn the hand with more than the allowable:
        no motion can be safe for them. Each with its ratio."""
        found = [(c, self.rule.bound_problem(c).rest_ratio()) for c in self.touching]
        return [(c, r) for c, r in found if r > 1.0]

    @property
    def final_depth(self) -> float:
        """Where the insertion ends, at rest: h_c + L, m."""
        return self.chamfer_end + self.insertion_depth

    def finish(self, t: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A profile through the chamfer, continued from its last sample (at its last
        chord's speed) by the fastest move to the final depth."""
        v0 = float((z[-1] - z[-2]) / (t[-1] - t[-2])) if len(t) > 1 else 0.0
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1e-4
        tm, zm = in_hole_move(self.final_depth - z[-1], v0, self.v_max, self.a_max,
                              max(dt, 1e-5))
        return np.r_[t, t[-1] + tm[1:]], np.r_[z, z[-1] + zm[1:]]

    def crossing_time(self, t: np.ndarray, z: np.ndarray, depth: float | None = None) -> float:
        """The first time z reaches the chamfer's end, or `depth` (linear between samples);
        inf if it never does."""
        depth = self.chamfer_end if depth is None else depth
        reached = np.flatnonzero(z >= depth)
        if not reached.size:
            return np.inf
        k = int(reached[0])
        if k == 0:
            return float(t[0])
        f = (depth - z[k - 1]) / (z[k] - z[k - 1])
        return float(t[k - 1] + f * (t[k] - t[k - 1]))

    def responses(self, t: np.ndarray, z: np.ndarray) -> list[ContactResponse]:
        """Every case under the profile through the exact contact, over the profile and the
        rule's settle horizon after it (simulated once per profile)."""
        return self._simulate(t, z, horizon=True)[0]

    def verdict(self, t: np.ndarray, z: np.ndarray) -> Verdict:
        """The safety rule's verdict: from the full simulation if there is one, else from one
        that stops once every case is in the hole (all the rule needs; later simulated peaks
        are then not reported)."""
        key = t.tobytes() + z.tobytes()
        if (key, True) in self._simulated:
            return self._simulated[(key, True)][1]
        return self._simulate(t, z, horizon=False)[1]

    def simulate_all(self, profiles: list[tuple[np.ndarray, np.ndarray]],
                     names: list[str] | None = None, doing: str = "{!r}") -> None:
        """The full simulations of several profiles (as `responses`, and kept), their cases
        sharing the processes at once. A SimulationError's `profile` is the index of the
        failing one in `profiles`; with `names`, its message starts with `doing` formatted
        with the failing profile's name (the case is named after it)."""
        keys = [t.tobytes() + z.tobytes() for t, z in profiles]
        todo = [i for i, k in enumerate(keys)
                if (k, True) not in self._simulated and k not in keys[:i]]
        try:
            self._simulate_many([profiles[i] for i in todo], horizon=True)
        except SimulationError as exc:
            if exc.profile is None:
                raise
            exc.profile = todo[exc.profile]
            if names is None:
                raise
            raise SimulationError(f"{doing.format(names[exc.profile])}: {exc}") from None

    def _simulate(self, t: np.ndarray, z: np.ndarray, horizon: bool
                  ) -> tuple[list[ContactResponse], Verdict]:
        key = (t.tobytes() + z.tobytes(), horizon)
        if key not in self._simulated:
            self._simulate_many([(t, z)], horizon)
        return self._simulated[key]

    def _simulate_many(self, profiles: list[tuple[np.ndarray, np.ndarray]], horizon: bool
                       ) -> None:
        if not profiles:
            return
        in_hole = [self.crossing_time(t, z) for t, z in profiles]
        # a profile that never gets below the chamfer is simulated over its own length and
        # the settle horizon: the rule then finds it never in the hole
        runs = [(t, z, None if horizon or not np.isfinite(T) else T + 10 * REPORT_DT)
                for (t, z), T in zip(profiles, in_hole)]
        simulated = simulate_contacts(self.model, self.cases, self.law, self.limits, runs,
                                      settle=self.rule.horizon, report_dt=REPORT_DT,
                                      workers=self.workers,
                                      read_until=[T + 10 * REPORT_DT for T in in_hole],
                                      later_dt=LATER_REPORT_DT, lean=not horizon,
                                      reltol=self.reltol, method=self.method)
        for (t, z), T, responses in zip(profiles, in_hole, simulated):
            # a verdict alone keeps no responses: a slow profile's are gigabytes
            self._simulated[(t.tobytes() + z.tobytes(), horizon)] = (
                responses if horizon else None, self.rule.judge(responses, T))
