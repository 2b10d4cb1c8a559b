# The default insertion task (SPEC sections 2-3). A user's task file may give any subset of
# these fields; the rest take the values below. Units are SI unless the name says otherwise.

chamfer_deg: 45.0        # alpha: the chamfer face's angle from the horizontal (Eq. 1)
peg_width_m: 0.020       # b: width of the square peg (Eq. 2); not in the paper (ERRATA 7)

misalignment:            # not in the paper (ERRATA 7)
  d_m: 5.0e-5            # d: the larger translational misalignment
  rho: 0.5               # the smaller one is rho*d in the unequal cases (0 <= rho <= 1)
  dtheta_rad: 2.0e-4     # the rotational misalignment about z

loads:                   # the allowable contact loads (SPEC section 2)
  mode: contact          # contact: a limit on each chamfer face's normal force; lateral: Fx, Fy given
  normal_max_N: 35.35533905932738   # contact mode: N_max = 25 N / sin 45 deg, the paper's 25 N at 45 deg
  mu: 0.0                # contact mode: friction coefficient on the chamfer face
  Fx_N: 25.0             # lateral mode: allowable Fx in {H}
  Fy_N: 25.0             # lateral mode: allowable Fy in {H}
  tau_z_Nm: 0.5          # both modes: allowable moment about z

# The misalignment cases of Fig. 2 / Fig. 12. dx and dy are multiples of d (a number, or
# "rho" for rho*d), dtheta a multiple of dtheta_rad. A case acts with the allowable loads of
# the directions it is misaligned in. Add, drop or change cases freely.
cases:
  a: {label: dx only, dx: 1, dy: 0, dtheta: 0}
  b: {label: dy only, dx: 0, dy: 1, dtheta: 0}
  c: {label: dx > dy, dx: 1, dy: rho, dtheta: 0}
  d: {label: dy > dx, dx: rho, dy: 1, dtheta: 0}
  e: {label: dθz only, dx: 0, dy: 0, dtheta: 1}
  f: {label: dx > dy and dθz, dx: 1, dy: rho, dtheta: 1}
  g: {label: dy > dx and dθz, dx: rho, dy: 1, dtheta: 1}
  h: {label: dx = dy and dθz, dx: 1, dy: 1, dtheta: 1}

signs: paper             # paper: the cases as listed; all: add every sign pattern of the
                         # multi-direction cases (SPEC section 3)
z_axis_limits: false     # true: the robot file's z-axis speed and acceleration bound the crossing

# An uncertain number is written {value: nominal, range: [lo, hi], source: where from}; the
# plan handed out is safe over every combination of the ranges (python -m studies.min_time
# --nominal plans at the values alone). Fields that may carry one: chamfer_deg, peg_width_m,
# loads.mu, contact.stiffness_N_m, contact.damping_s_m, hole.clearance_m (and, in the robot
# file, the links, the joints and the gripper).
contact:                 # the compliant contact that validates profiles (models/contact.py)
  stiffness_N_m:         # k_c: vertical contact force per metre of penetration into the chamfer
    value: 1.0e+7        # (steel parts with a compliant gripper: 1e6-1e8; see MODEL.md)
    range: [5.0e+6, 2.0e+7]
    source: "assumed: a factor of two either way of the nominal, until it is measured"
  damping_s_m:           # c_c: Hunt-Crossley damping, lambda = k_c p (1 + c_c dp/dt)
    value: 0.2
    range: [0.1, 0.5]
    source: "0.1-0.5 s/m reported for steel on steel"

hole:                    # the hole as the compliant contact models it (SPEC section 7)
  clearance_m:           # c: per-side radial clearance. The rigid plan (Eqs. 1-4) keeps zero
    value: 1.0e-5        # clearance, as in the paper
    range: [3.5e-6, 2.05e-5]
    source: "ISO 286 H7/g6 at 20 mm: diametral clearance 7-41 um, 3.5-20.5 um per side; 10 um its middle"
  insertion_depth_m: 5.0e-3   # L: the insertion ends this far below the chamfer's lower edge (assumed)
  rigid_clearance: false # true: the rigid plan (Eq. 4) counts the clearance too: a case is
                         # through the chamfer at its lower edge h - c tan(alpha), not at h

approach:                # the approach stage before the chamfer (studies.experiment, studies.cycle)
  height_m: 0.025        # assumed: the paper gives none; 25 mm makes its 5 % constant-speed
                         # cycle (0.025 m/s with the robot file's assumed 0.5 m/s) about 1 s

workspace:               # where the fixture may go (python -m studies.placement): the hole's
                         # place on the table and the hand angle, each as [lo, hi] (lo = hi
                         # fixes it); the default: 100 mm x 100 mm and +-30 deg around the
                         # paper's configuration (hole at (0.046, 0.362) m, hand at 153.9 deg)
  x_m: [0.0, 0.1]
  y_m: [0.31, 0.41]
  phi_deg: [124.0, 184.0]
  elbow: both            # both, or +1 (theta2 > 0, the paper's) or -1 alone
