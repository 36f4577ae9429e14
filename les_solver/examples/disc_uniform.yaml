# Validation: one disc with C_T' = 4/3 in a uniform laminar inflow (slip walls, no ABL).
# Momentum theory: a = 1/4, C_P = 0.5625. Cross-section 8D x 8D (1.2 % blockage), D/8 grid.
domain: {lx: 2016.0, ly: 1008.0, lz: 1008.0}
grid: {nx: 128, ny: 64, nz: 64}
time: {cfl: 0.4, spinup: 150.0, average: 50.0}
physics: {sgs: smagorinsky, bottom: slip, pressure_gradient: false}
inflow: {kind: uniform, speed: 8.0, fringe_start: 0.8}
turbines:
  - {x: 504.0, y: 504.0, hub_height: 504.0, ct_prime: 1.3333333333333333}
output: {sample_every: 1, progress_every: 10.0}
