# Actuation-sequence planning: reach a tip position that one bend cannot reach (a single unlocked bend
# covers only a surface), choosing the lock order among {0, 8, 16} (up to two steps) and every step's
# tensions, ranked by stiffness (lowest CMI first) plus 0.01 sum (tau / tau_90)^2 of tension effort.
# Run: tdcr-nlp plan configs/inverse/plan_tip.yaml --out DIR
kind: plan
name: plan_tip
scenario: ../paper_case1.yaml
gravity_m_s2: [0.0, 0.0, 0.0]
target:
  tip_position_m: [0.04623, 0.0, 0.21576]
  position_tolerance_m: 1.0e-4
lock_disks: [0, 8, 16]
max_steps: 2
stiffness: max              # max (lowest CMI), min (highest CMI) or none (least tension effort)
effort_weight: 0.01
max_tension_N: 10.0
