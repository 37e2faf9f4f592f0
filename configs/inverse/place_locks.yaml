# Compliance-optimal placement of one intermediate lock for the seed study's C- and S-shape recipes
# (seed Fig. 7): configuration 1 ({0}, tau1), ({0, d}, tau2) and configuration 2 ({16}, tau1), ({d, 16}, tau2),
# exhaustive over d = 1..15, lowest CMI; writes rows.csv and the CMI landscape (PNG).
# Run: tdcr-nlp place-locks configs/inverse/place_locks.yaml --out DIR
kind: place_locks
name: place_locks_one
scenario: ../paper_case1.yaml       # robot and model; no gravity or friction in the study
shapes: [C, S]
configurations: [1, 2]
n_locks: 1
objective: min
