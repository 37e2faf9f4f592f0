# Robustness map (issue 4): 1000 seeded random scenes on the seed robot with locks at {0, 4, 8, 12, 16}
# (1-4 steps engaging and releasing random lock subsets, tensions up to twice the 90-degree tension, gravity
# on or off, friction 0-0.3, tip loads). Every scene by the default chain with continuous loading; for the
# first direct_subset scenes every step is also solved directly (warm and cold) by each method.
# compiled: every Function the continuation, the direct solves and the census evaluate runs as compiled C (the
# same rows bit for bit; about 58 s instead of 127 s on 2 cores once the 11 libraries are in the build cache,
# whose first compile makes the first run about 2.8 min; the CasADi virtual machine where no C compiler works;
# docs/benchmarks.md, "The robustness study compiled, census and direct solves too").
kind: robustness
name: robustness
scenes: 1000
seed: 2026
methods: [newton, chord, ipopt, least_squares, pseudo_transient]
direct_subset: 250
locking: internal_moment
compiled: true
