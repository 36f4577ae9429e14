# two_turbines_coarse.yaml with 4D more behind the turbines (21D long): the fringe starts
# 14.85D behind the first turbine instead of 11.45D (the wake bench's check that the fringe does
# not shorten the 4-10D fit window: bench/les_wake_validation.py --case THIS --single-only)
domain: {lx: 2646.0, ly: 882.0, lz: 500.0}
grid: {nx: 106, ny: 36, nz: 20}
time: {dt: 1.0, spinup: 600.0, average: 1200.0}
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
