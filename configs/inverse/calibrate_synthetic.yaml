# Calibration of Young's modulus and the measurement rotation (3 angles) from measured disk positions.
# Measurements: a CSV with columns config_id, disk, x_m, y_m, z_m (disk 0..n, metres, measurement frame,
# origin at the base disk centre), given as measurements_csv; here they are made by the model instead
# (synthetic: E = 49 GPa, rotation (1, -2, 3) deg, 0.5 mm noise) and written to DIR/measurements.csv.
# Statistics of the held-out configurations at disks 8 and 16, % of length, per group (seed Table I).
# Run: tdcr-nlp calibrate configs/inverse/calibrate_synthetic.yaml --out DIR
kind: calibrate
name: calibrate_synthetic
scenario: ../paper_case1.yaml       # nominal robot (E = 53 GPa), model, solver and gravity
synthetic:
  youngs_modulus_Pa: 49.0e9
  angles_deg: [1.0, -2.0, 3.0]
  noise_m: 0.5e-3
  seed: 5
gravity_frame: base                 # base: gravity as in the scenario; measurement: rotated with the fit
method: gauss_newton                # or ipopt (full space; slower to build)
report_disks: [8, 16]
holdout: [c1_c, c2_c, c3_b]
configurations:
  c1_a: {group: case 1, sequence: [{locked: [0], tensions_N: [2.94, 0.49, 0.49]}, {locked: [0, 8], tensions_N: [0.49, 2.45, 0.49]}]}
  c1_b: {group: case 1, sequence: [{locked: [0], tensions_N: [1.96, 0.49, 1.47]}, {locked: [0, 8], tensions_N: [0.49, 0.49, 2.94]}]}
  c1_c: {group: case 1, sequence: [{locked: [0], tensions_N: [0.49, 2.45, 0.49]}, {locked: [0, 8], tensions_N: [2.45, 0.49, 0.49]}]}
  c2_a: {group: case 2, sequence: [{locked: [16], tensions_N: [2.94, 0.49, 0.49]}, {locked: [8, 16], tensions_N: [0.49, 2.45, 0.49]}]}
  c2_b: {group: case 2, sequence: [{locked: [16], tensions_N: [0.49, 0.49, 2.45]}, {locked: [8, 16], tensions_N: [1.96, 0.49, 0.49]}]}
  c2_c: {group: case 2, sequence: [{locked: [16], tensions_N: [1.47, 1.47, 0.49]}, {locked: [8, 16], tensions_N: [0.49, 0.49, 2.45]}]}
  c3_a: {group: case 3, sequence: [{locked: [0], tensions_N: [2.45, 0.49, 0.49]}, {locked: [0, 4], tensions_N: [0.49, 2.45, 0.49]}, {locked: [0, 4, 12], tensions_N: [0.49, 0.49, 2.45]}]}
  c3_b: {group: case 3, sequence: [{locked: [0], tensions_N: [0.49, 1.96, 0.49]}, {locked: [0, 4], tensions_N: [0.49, 0.49, 1.96]}, {locked: [0, 4, 12], tensions_N: [1.96, 0.49, 0.49]}]}
