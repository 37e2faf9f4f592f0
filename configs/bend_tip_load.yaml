# Unlocked bend under gravity with a 5 g weight hung from the tip.
name: bend_tip_load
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
  friction_coefficient: 0.0
gravity_m_s2: [0.0, 0.0, -9.81]
model:
  locking: internal_moment
  rod_points: 10
sequence:
  - locked: [0]
    tensions_N: [1.7132, 0.0, 0.0]
  - locked: [0]
    tensions_N: [1.7132, 0.0, 0.0]
    label: tip weight
    loads:
      - {disk: 16, force_N: [0.0, 0.0, -0.049]}
