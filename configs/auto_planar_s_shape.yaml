# model: auto on a planar scene: the seed's S-shape (configuration 1, d = 8) without gravity.
# Symmetric about the x-z plane, so the planar reduction is chosen (exact), with no gravity or load terms.
name: auto_planar_s_shape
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
model: {auto: true, tolerance_m: 1.0e-5, locking: internal_moment}
sequence:
  - locked: [0]
    tensions_N: [1.713, 0.0, 0.0]
  - locked: [0, 8]
    tensions_N: [0.0, 3.426, 3.426]
compliance: true
