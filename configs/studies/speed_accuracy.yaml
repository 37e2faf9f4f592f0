# Speed against accuracy (issue 4): every PCC variant and solver on a fixed set of scenes, timed, with the
# tip and disk-position errors against the finest Cosserat grid. Writes rows.csv and speed_vs_accuracy.png.
kind: speed_accuracy
name: speed_accuracy
scenes: [../bend_90.yaml, ../unlocked_3d_bend.yaml, ../bend_tip_load.yaml, ../paper_case1.yaml, ../paper_case2.yaml, ../paper_case3.yaml]
solvers: [newton, chord, ipopt, least_squares]
compiled: true           # adds compiled newton and chord rows for the base variants (the same results bit for bit;
                         # the first run compiles 8 libraries: 4.1 min instead of 2.9; docs/benchmarks.md)
cosserat_grids:
  - {scheme: rk4, intervals_per_subsegment: 1}
  - {scheme: rk4, intervals_per_subsegment: 2}
  - {scheme: rk4, intervals_per_subsegment: 4}
  - {scheme: collocation, collocation_degree: 2, intervals_per_subsegment: 2}
reference: {scheme: collocation, collocation_degree: 3, intervals_per_subsegment: 4}
repeats: 3
