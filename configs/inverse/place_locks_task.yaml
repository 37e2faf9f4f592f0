# Lock placement for a task: where to put two locks among disks 1..15 (a base lock at disk 0 engages first)
# so that the robot reaches a tip position as stiffly as possible. 105 layouts; for each, the plan NLP finds the
# three steps' tensions (reach the target, then the lowest CMI within the tolerance plus 0.01 sum (tau/tau_90)^2),
# verified by a forward run; feasible layouts ranked by CMI, infeasible ones listed with the reason.
# Writes layouts.csv (ranked), landscape.png (d1-d2 map), best_layouts.png (the best three shapes), result.json.
# Run: tdcr-nlp place-locks configs/inverse/place_locks_task.yaml --out DIR   (--workers N, --scheduler ADDRESS)
kind: place_locks
name: place_locks_task
scenario: ../paper_case1.yaml
gravity_m_s2: [0.0, 0.0, 0.0]
n_locks: 2
objective: min                 # min: stiffest layout first; max: most compliant first
task:
  target:
    tip_position_m: [0.04623, 0.0, 0.21576]
    position_tolerance_m: 1.0e-4
  candidate_disks: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
  fixed_locks: [0]
  lock_order: proximal_first   # proximal_first, distal_first or every (each permutation its own layout)
  measure: cmi                 # cmi, or compliance_along with direction: [x, y, z]
  tensions: stiffest           # stiffest (or most compliant for objective max) or least_effort
  effort_weight: 0.01
