# Seed case 2: locks at {8, 16}, Z = ({16}, tau1), ({8, 16}, tau2).
# With capstan friction mu = 0.1 at every tendon hole.
name: paper_case2_friction
robot:
  length_m: 0.24
  n_disks: 16
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}
  rods:
    radius_m: 4.25e-3
    angles_deg: [60, 180, 300]
    diameter_m: 0.5e-3
  tendons:
    - {angle_deg: 0,   radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 120, radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 240, radius_m: 4.25e-3, end_disk: 16}
  disk_mass_kg: 0.2e-3
  lock_disks: [0, 8, 16]
  lock_mass_kg: 1.0e-3
  friction_coefficient: 0.1
gravity_m_s2: [0.0, 0.0, -9.81]
model:
  locking: internal_moment
  rod_points: 10
sequence:
  - locked: [16]
    tensions_N: [0.49, 3.43, 0.49]
  - locked: [8, 16]
    tensions_N: [0.49, 0.49, 2.94]
