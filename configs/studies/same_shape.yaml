# Seed paper section VI-B: the same shape with different stiffness.
# ({0}, tau1), ({0, d}, tau2) against ({16}, tau2), ({d, 16}, tau1), tau1 = (tau, 0, 0), tau2 = 2 (0, tau, tau).
kind: same_shape
name: same_shape
scenario: ../paper_case1.yaml
d_values: [4, 8, 12]
lockings: [internal_moment, rod_axial]
