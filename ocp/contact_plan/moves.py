"""The rigid z-axis moves around the chamfer crossing, in closed form.

Before first contact nothing touches the peg: the approach only adds time and sets the speed
at which the peg meets the chamfer. Below the chamfer's lower edge the walls push laterally
and their friction acts along z, so how the peg travels down to the insertion depth does not
change the lateral loads: that travel is the z axis's own fastest move, the same for every
strategy. Both durations are closed-form within the axis's speed and acceleration limits.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from models.errors import InputError


def rest_to_rest_time(distance: float, v_max: float, a_max: float) -> float:
    """The shortest move over `distance` from rest to rest with |ż| ≤ v_max, |z̈| ≤ a_max:
    trapezoidal when the distance allows full speed, triangular otherwise."""
    if distance <= v_max**2 / a_max:
        return 2.0 * np.sqrt(distance / a_max)
    return distance / v_max + v_max / a_max


def arrive_at_speed_time(distance: float, v: float, a_max: float) -> float:
    """From rest, accelerating at a_max to v and holding it: the time to cover `distance`."""
    if distance < v**2 / (2.0 * a_max):
        raise InputError(f"task.approach.height_m: {distance:g} m is too short to reach "
                         f"{v:g} m/s at {a_max:g} m/s^2")
    return v / (2.0 * a_max) + distance / v


def approach_time(v_c, height: float, v_max: float, a_max: float):
    """The shortest rigid move from rest over `height` that ends at speed
    v_c ≤ min(v_max, √(2 a_max height)), with |ż| ≤ v_max, |z̈| ≤ a_max: accelerate, (cruise,)
    decelerate to v_c. Works on numbers and
    CasADi expressions (it is C¹ in v_c)."""
    if height <= 0.0:
        return 0.0 * v_c
    if not np.isfinite(a_max):
        return height / v_max + 0.0 * v_c
    peak = ca.sqrt((2.0 * a_max * height + v_c**2) / 2.0)
    short = (2.0 * peak - v_c) / a_max
    cruise = (2.0 * v_max - v_c) / a_max + (height - (2.0 * v_max**2 - v_c**2)
                                            / (2.0 * a_max)) / v_max
    out = ca.if_else(peak <= v_max, short, cruise) if np.isfinite(v_max) else short
    return float(out) if isinstance(v_c, (int, float)) else out


def _fastest_stop(distance: float, v0: float, v_max: float, a_max: float):
    """The fastest move over `distance` from speed v0 to rest: its phases' durations
    (accelerate, cruise, brake) and z(s) in closed form."""
    v0 = min(max(v0, 0.0), v_max)
    peak = min(v_max, np.sqrt(a_max * distance + 0.5 * v0**2))
    t1 = max(peak - v0, 0.0) / a_max                  # accelerate
    d1 = (v0 + peak) / 2.0 * t1
    t3 = peak / a_max                                 # brake
    d3 = peak**2 / (2.0 * a_max)
    t2 = max(distance - d1 - d3, 0.0) / peak if peak > 0.0 else 0.0

    def z_at(s):
        a = np.minimum(s, t1)
        b = np.clip(s - t1, 0.0, t2)
        c = np.clip(s - t1 - t2, 0.0, t3)
        return (v0 * a + 0.5 * a_max * a**2 + peak * b + peak * c - 0.5 * a_max * c**2)

    def v_at(s):
        return v0 + a_max * np.minimum(s, t1) - a_max * np.clip(s - t1 - t2, 0.0, t3)

    return (t1, t2, t3), z_at, v_at


def in_hole_move(distance: float, v0: float, v_max: float, a_max: float, dt: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The fastest move over `distance` from speed v0 (≥ 0) to rest with ż ≤ v_max,
    |z̈| ≤ a_max: accelerate (or not), cruise at v_max if reached, brake to rest. Returns its
    samples (t, z) from t = 0, z = 0, every dt at most, ending at rest at `distance`. A start
    too fast to stop within the distance brakes at once and ends past it."""
    (t1, t2, t3), z_at, _ = _fastest_stop(distance, v0, v_max, a_max)
    total = t1 + t2 + t3
    t = np.unique(np.r_[np.arange(0.0, total, dt), t1, t1 + t2, total])
    t = t[np.r_[np.diff(t) > 1e-6 * dt, True]]      # no sliver beside a breakpoint
    return t, z_at(t)


def rest_to_rest_move(distance: float, through: float, v_max: float, a_max: float, dt: float
                      ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The z axis's fastest move over `distance` from rest to rest (`rest_to_rest_time` long),
    sampled every dt at most and at the instant it passes `through` (0 ≤ through ≤
    distance): its samples (t, z) from t = 0, z = 0, that instant, s, and the speed then."""
    (t1, t2, t3), z_at, v_at = _fastest_stop(distance, 0.0, v_max, a_max)
    total = t1 + t2 + t3
    at = 0.0 if through <= 0.0 else total if through >= distance else float(
        brentq(lambda s: float(z_at(s)) - through, 0.0, total, xtol=1e-15, rtol=1e-15))
    t = np.unique(np.r_[np.arange(0.0, total, dt), t1, t1 + t2, at, total])
    t = t[np.r_[np.diff(t) > 1e-6 * dt, True] | (t == at)]
    z = z_at(t)
    z[t == at] = through
    return t, z, at, float(v_at(at))


def approach_profile(height: float, v_c: float, v_max: float, a_max: float, dt: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The move `approach_time` times: from rest, accelerate at a_max, cruise at v_max if
    reached, decelerate to v_c over `height`. Its samples (t, z) from t = 0, z = 0, every dt
    at most, ending at `height`."""
    peak = min(v_max, np.sqrt((2.0 * a_max * height + v_c**2) / 2.0))
    t1, t3 = peak / a_max, (peak - v_c) / a_max
    d1, d3 = peak**2 / (2.0 * a_max), (peak**2 - v_c**2) / (2.0 * a_max)
    t2 = max(height - d1 - d3, 0.0) / peak
    total = t1 + t2 + t3
    t = np.unique(np.r_[np.arange(0.0, total, dt), t1, t1 + t2, total])
    t = t[np.r_[np.diff(t) > 1e-6 * dt, True]]

    a = np.minimum(t, t1)
    b = np.clip(t - t1, 0.0, t2)
    c = np.clip(t - t1 - t2, 0.0, t3)
    z = 0.5 * a_max * a**2 + peak * b + peak * c - 0.5 * a_max * c**2
    return t, z
