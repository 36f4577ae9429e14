# The two-turbine case at D/8 (15.75 m), between the coarse D/5 case and the paper's D/10:
# the resolution at which the single-turbine wake's growth rate k* is validated
# (bench/les_wake_validation.py --case les_solver/examples/two_turbines_d8.yaml; about 35 minutes
# on one core: the precursor 20 min, each run 8 min). dt 0.8 s keeps the CFL number near 0.7.
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 136, ny: 56, nz: 32}
# 40 minutes of averaging: with 20, the fitted k* depended on the realisation (0.018 and 0.022
# for precursor seeds 0 and 1), since the ABL's streaks stay put for longer than that
# (docs/validation.md, item 4).
time: {dt: 0.8, spinup: 600.0, average: 2400.0}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.85
  fringe_end: 1.0
  precursor: {spinup: 7200.0}
turbines:
  - {x: 378.0, y: 441.0, ct: 0.75}
  - {x: 1260.0, y: 441.0, ct: 0.75}
output: {sample_every: 1, progress_every: 30.0}
