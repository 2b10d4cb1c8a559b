"""The insertion problem: task, misalignment cases, compatibility (Eqs. 1–4), profiles,
the minimum-time optimal control problem and its verification."""
