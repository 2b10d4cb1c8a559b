"""Whole insertion strategies: an approach stage down to first contact, then the chamfer
crossing (Section 4 of the paper).

The time origin of a strategy's contact profile is first contact (z = 0, the robot at rest
and unloaded, since nothing touches it before); the approach before it is a rigid z-axis move
that only adds time and sets the speed at first contact. The cycle time is the approach plus
the crossing, up to z = H.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.errors import InputError
from ocp.baseline import SampledProfile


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


@dataclass
class Strategy:
    name: str
    t: np.ndarray              # contact profile from first contact, s
    z: np.ndarray              # insertion, m (z = 0 at first contact)
    contact_speed: float       # ż at first contact, m/s
    approach_s: float          # time from the start height to first contact
    crossing_s: float          # planned time from first contact to z = H

    @property
    def cycle_s(self) -> float:
        return self.approach_s + self.crossing_s


def constant_speed_strategy(speed: float, H: float, height: float, a_max: float,
                            dt: float) -> Strategy:
    """The conventional insertion: one programmed speed for the approach and the crossing."""
    T = H / speed
    t = np.r_[np.arange(0.0, T, dt), T]
    return Strategy(name=f"constant {speed * 1e3:.4g} mm/s", t=t, z=speed * t,
                    contact_speed=speed, approach_s=arrive_at_speed_time(height, speed, a_max),
                    crossing_s=T)


def stop_and_cross_strategy(profile: SampledProfile, height: float, v_max: float,
                            a_max: float) -> Strategy:
    """The paper's varying-speed insertion: full speed for the approach, a stop at first
    contact, then the crossing profile from rest."""
    return Strategy(name=f"full-speed approach, stop, {profile.name}", t=profile.t, z=profile.z,
                    contact_speed=0.0, approach_s=rest_to_rest_time(height, v_max, a_max),
                    crossing_s=profile.crossing)
