"""Inverse kinematics of the SCARA's planar arm: the joint angles that put the hand point at a
hole (x, y) with the hand at angle φ (SPEC §1: p = (a1 c1 + a2 c12, a1 s1 + a2 s12),
φ = θ1 + θ2 + θ3)."""

from __future__ import annotations

import numpy as np

from models.errors import InputError
from models.robot import RobotParameters


def hand_position(robot: RobotParameters, theta: np.ndarray) -> tuple[float, float, float]:
    """(x, y, φ) of the hand point for joint angles θ."""
    t1, t2, t3 = theta
    return (robot.a1 * np.cos(t1) + robot.a2 * np.cos(t1 + t2),
            robot.a1 * np.sin(t1) + robot.a2 * np.sin(t1 + t2), t1 + t2 + t3)


def joint_angles(robot: RobotParameters, x: float, y: float, phi: float,
                 elbow: int = 1) -> np.ndarray:
    """θ with the hand point at (x, y) and hand angle φ; elbow = +1 (θ2 > 0) or −1."""
    if elbow not in (1, -1):
        raise InputError(f"hole.elbow: +1 or -1, got {elbow!r}")
    a1, a2 = robot.a1, robot.a2
    c2 = (x * x + y * y - a1 * a1 - a2 * a2) / (2.0 * a1 * a2)
    if not -1.0 < c2 < 1.0:
        raise InputError(f"hole: ({x:g}, {y:g}) m is outside the reachable annulus "
                         f"{abs(a1 - a2):g}-{a1 + a2:g} m (or on its edge, a singular arm)")
    t2 = elbow * np.arccos(c2)
    t1 = np.arctan2(y, x) - np.arctan2(a2 * np.sin(t2), a1 + a2 * np.cos(t2))
    return np.array([t1, t2, phi - t1 - t2])
