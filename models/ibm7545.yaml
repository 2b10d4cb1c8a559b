# IBM 7545 SCARA robot, as modelled in the paper (Appendix A.2) and SPEC section 1.
# Every number carries its unit and where it comes from. Units may be any of those listed in
# models/parameters.py (kg, m or mm, deg or rad, ...); the loader converts to SI.
name: IBM 7545
links:
  m1: {value: 12.7, unit: kg, source: "Appendix A.2"}
  m2: {value: 4.35, unit: kg, source: "Appendix A.2"}
  m3: {value: 1.34, unit: kg, source: "Appendix A.2"}
  a1: {value: 0.4, unit: m, source: "Appendix A.2"}
  a2: {value: 0.25, unit: m, source: "Appendix A.2"}
  a1_star: {value: 0.153, unit: m, source: "Appendix A.2 (the copy's 'mg m' read as m, ERRATA 2)"}
  a2_star: {value: 0.084, unit: m, source: "Appendix A.2"}
  I1: {value: 0.454, unit: kg m^2, source: "Appendix A.2 (the copy's 'kg m' read as kg m^2, ERRATA 2)"}
  I2:
    value: 0.06
    range: [0.02, 0.10]
    unit: kg m^2
    source: "estimated (ERRATA 1): missing from the copy; I1 is 2.68 x a uniform rod's value, the same ratio for link 2 gives 0.061; the range is ERRATA 1's sensitivity span"
  I3: {value: 2.27e-4, unit: kg m^2, source: "Appendix A.2"}
joints:
  k:
    value: [36722.0, 8878.0, 4500.0]
    range: [[25705.4, 6214.6, 3150.0], [47738.6, 11541.4, 5850.0]]
    unit: N m/rad
    source: "Appendix A.2; the range assumed: a joint's stiffness is rarely known better than +-30 % (notebook 05)"
  c: {value: [0.0, 0.0, 0.0], unit: N m s/rad, source: "assumed: no joint damping, as in the paper"}
  # modal damping ratio per mode, slowest first (24, 36, 709 Hz at the set-point); C adds
  # M0 Φ diag(2 ζ ω) Φᵀ M0 to the joint dampers above
  damping_ratio: {value: [0.0, 0.0, 0.0], unit: "1", source: "assumed: no damping, as in the paper"}
configuration:
  theta0: {value: [45.0, 116.45, -7.56], unit: deg, source: "Section 3.1"}
z_axis:
  v_max: {value: 0.5, unit: m/s, source: "assumed: the paper gives no z-axis full speed"}
  a_max: {value: 10.0, unit: m/s^2, source: "assumed: the paper gives no z-axis acceleration"}
gripper:
  lateral_compliance:
    value: 0.0
    range: [0.0, 1.0e-7]
    unit: m/N
    source: "assumed: a rigid gripper, as in the paper (the peg's lateral deflection is the hand's); the range assumed: from rigid to a give of 0.1 um/N (fingers of 10 N/um)"
