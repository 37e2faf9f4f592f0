# Seed section VI-B as an inverse problem: the S-shape made by configuration 1,
#   ({0}, (tau, 0, 0)), ({0, 8}, 2 (0, tau, tau)),  tau = the robot's 90-degree tension,
# reproduced by the configuration-2 layouts ({16}, ?), ({8, 16}, ?). The seed's swap
# ({16}, 2 (0, tau, tau)), ({8, 16}, (tau, 0, 0)) is the warm start (0.57 mm off at its worst disk).
# Then (phase 2) the most compliant tensions with every disk within 0.5 mm of the target.
# No gravity (as in seed section VI). Run: tdcr-nlp same-shape configs/inverse/same_shape_vi_b.yaml --out DIR
kind: same_shape
name: same_shape_vi_b_d8
scenario: ../paper_case1.yaml          # robot, model and solver (its sequence is not used)
gravity_m_s2: [0.0, 0.0, 0.0]
target_sequence:
  - {locked: [0], tensions_tau: [1.0, 0.0, 0.0]}
  - {locked: [0, 8], tensions_tau: [0.0, 2.0, 2.0]}
sequence:
  - {locked: [16], tensions_tau: [0.0, 2.0, 2.0]}
  - {locked: [8, 16], tensions_tau: [1.0, 0.0, 0.0]}
cmi_objective: max
shape_tolerance_m: 0.5e-3
max_tension_N: 10.0
