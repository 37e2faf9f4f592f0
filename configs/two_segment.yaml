# A two-segment robot: six tendons, three ending at the tip (disk 16) and three mid-way (disk 8),
# with the seed robot's passive rods and locks at 0 and 8 (the proximal segment can be locked).
name: two_segment
robot:
  length_m: 0.24
  n_disks: 16
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}
  rods:
    radius_m: 4.25e-3
    angles_deg: [90, 210, 330]
    diameter_m: 0.5e-3
  tendons:
    - {angle_deg: 0,   radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 120, radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 240, radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 60,  radius_m: 4.25e-3, end_disk: 8}
    - {angle_deg: 180, radius_m: 4.25e-3, end_disk: 8}
    - {angle_deg: 300, radius_m: 4.25e-3, end_disk: 8}
  disk_mass_kg: 0.2e-3
  lock_disks: [0, 8]
  lock_mass_kg: 1.0e-3
gravity_m_s2: [0.0, 0.0, -9.81]
model:
  locking: internal_moment
  rod_points: 10
sequence:
  - locked: [0]
    tensions_N: [0.0, 0.0, 0.0, 1.96, 0.49, 0.49]
    label: bend the proximal segment
  - locked: [0]
    tensions_N: [0.49, 1.96, 0.49, 1.96, 0.49, 0.49]
    label: bend the distal segment the other way
  - locked: [0, 8]
    tensions_N: [0.49, 0.49, 2.45, 0.49, 0.49, 0.49]
    label: lock the proximal segment, swing the distal one
compliance: true
