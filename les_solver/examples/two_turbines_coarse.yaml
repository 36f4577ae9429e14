# The two-turbine case at D/5 (about 25 m) with a 1 s time step and 20 minutes of averaging:
# minutes on a laptop. The multi-fidelity study's cheap LES level.
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 86, ny: 36, nz: 20}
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
output: {sample_every: 1, progress_every: 10.0}
