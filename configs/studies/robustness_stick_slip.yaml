# Robustness map with stick-slip friction at the tendon holes (docs/model.md section 3.4): the scenes of
# robustness.yaml (the same seed and ranges: 1000 scenes on the seed robot with locks at {0, 4, 8, 12, 16},
# tensions up to twice the 90-degree tension, gravity on or off, friction 0-0.3, tip loads), every one by the
# default chain with continuous loading and the stick-slip active set. No direct solves (direct_subset: 0):
# this sweep asks whether every scene converges to a stable equilibrium, not which method finds it.
# compiled: the residual and its dense stick-slip Jacobian run as compiled C (the same answers, 2-3x faster;
# about 70 s of compiler CPU per stick-slip core the first time, then cached; docs/benchmarks.md).
kind: robustness
name: robustness_stick_slip
scenes: 1000
seed: 2026
methods: [newton, chord, ipopt, least_squares, pseudo_transient]
direct_subset: 0
locking: internal_moment
friction_model: stick_slip
compiled: true
