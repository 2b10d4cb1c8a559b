# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 06 — Joint damping and the fastest safe insertion
#
# The paper's robot has no joint damping (the robot file's `joints.damping_ratio`, a modal
# damping ratio ζ per mode, is 0 by default). With ζ = 0 the arm rings for ever once the peg is
# in the hole, and the safety rule bounds every later wall load by the energy left in the arm
# (MODEL.md §12); damping takes that energy away while the peg crosses the chamfer. How much
# faster may the insertion be, and how do its loads look, at ζ = 0, 0.01, 0.02, 0.05?

# %%
import matplotlib.pyplot as plt
from _common import QUICK, output_dir, save_results, show

from models.robot import load_robot
from models.scara import ScaraModel
from ocp.contact_plan.contact_optimum import contact_optimum
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.strategies import largest_safe_cap
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline

out = output_dir("06_joint_damping")
task = load_task()
cases = build_cases(task)
if QUICK:                                    # one case, two ratios: the CI's reduced grid
    cases = [c for c in cases if c.name == "a"]
ratios = [0.0, 0.05] if QUICK else [0.0, 0.01, 0.02, 0.05]
rows = []
for zeta in ratios:
    robot = load_robot().replace(damping_ratio=(zeta, zeta, zeta))
    model = ScaraModel(robot)
    insertion = InsertionTask.of(model, task, cases)
    b = plan_baseline(model, cases)
    paper, cap = largest_safe_cap(insertion, b.min_curve, b.H)
    optimum = contact_optimum(insertion, paper, reference=False)
    verdict = optimum.verdict
    rows.append({"zeta": zeta, "paper_cycle_s": paper.cycle_s, "cycle_s": optimum.strategy.cycle_s,
                 "crossing_s": optimum.strategy.crossing_s,
                 "peak_on_chamfer": max(c.peak_ratio for c in verdict.cases),
                 "later_bound": max(c.bound.ratio for c in verdict.cases),
                 "verdict": verdict.status})
    print(f"zeta {zeta:.2f}: paper made safe {paper.cycle_s * 1e3:.2f} ms (cap {cap * 1e3:.3f} "
          f"mm/s), contact optimum {optimum.strategy.cycle_s * 1e3:.2f} ms (chamfer "
          f"{optimum.strategy.crossing_s * 1e3:.2f} ms), largest load on the chamfer "
          f"{rows[-1]['peak_on_chamfer']:.3f}, bound on every later load "
          f"{rows[-1]['later_bound']:.3f}: {verdict.status}")

# %%
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
z = [r["zeta"] for r in rows]
ax1.plot(z, [r["paper_cycle_s"] * 1e3 for r in rows], "o-", label="paper's strategy made safe")
ax1.plot(z, [r["cycle_s"] * 1e3 for r in rows], "o-", label="contact optimum")
ax1.set_xlabel("modal damping ratio ζ (every mode)")
ax1.set_ylabel("cycle [ms]")
ax1.legend()
ax2.plot(z, [r["peak_on_chamfer"] for r in rows], "o-", label="largest load on the chamfer")
ax2.plot(z, [r["later_bound"] for r in rows], "o-", label="bound on every later load")
ax2.axhline(1.0, color="r", ls="--", lw=0.8)
ax2.set_xlabel("modal damping ratio ζ (every mode)")
ax2.set_ylabel("load / allowable (contact optimum)")
ax2.legend()
for ax in (ax1, ax2):
    ax.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(out / "joint_damping.png", dpi=110)
plt.close(fig)
show(out / "joint_damping.png")

# %% [markdown]
# ## Conclusion

# %%
first, last = rows[0], rows[-1]
save_results(out, rows=rows)
print(f"Conclusion: from ζ = {first['zeta']:g} to ζ = {last['zeta']:g} the fastest safe cycle "
      f"goes from {first['cycle_s'] * 1e3:.1f} to {last['cycle_s'] * 1e3:.1f} ms "
      f"({1 - last['cycle_s'] / first['cycle_s']:+.1%} shorter) and the paper's strategy made "
      f"safe from {first['paper_cycle_s'] * 1e3:.1f} to {last['paper_cycle_s'] * 1e3:.1f} ms; "
      f"every plan is verified safe: "
      f"{all(r['verdict'] == 'safe' for r in rows)}.")
