# Seed paper Fig. 7 (section VI-C): CMI against the middle lock disk d, locks at {0, d, 16},
# configuration 1 ({0}, tau1), ({0, d}, tau2) and configuration 2 ({16}, tau1), ({d, 16}, tau2),
# C- and S-shapes, no gravity, no friction, both locking formulations.
kind: lock_position_compliance
name: fig7_lock_position
scenario: ../paper_case1.yaml
d_values: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
lockings: [internal_moment, rod_axial]
shapes: [C, S]
configurations: [1, 2]
