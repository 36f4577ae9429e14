# Validation: one disc with C_T' = 4/3 in a uniform laminar inflow (slip bottom and top,
# periodic sides, no ABL). Momentum theory: a = 1/4, C_P = 0.5625. D/6 grid, 8D x 5D x 5D
# (3 % blockage changes C_P by under 0.5 %), disc 2.5D downstream of the fringe's end.
# CI-sized (tests/les_turbines/test_disc_validation.py); bench/les_disc_validation.py refines it.
domain: {lx: 1008.0, ly: 630.0, lz: 630.0}
grid: {nx: 48, ny: 30, nz: 30}
time: {cfl: 0.4, spinup: 48.0, average: 12.0}
physics: {sgs: smagorinsky, bottom: slip, pressure_gradient: false}
inflow: {kind: uniform, speed: 8.0, fringe_start: 0.8}
turbines:
  - {x: 315.0, y: 315.0, hub_height: 315.0, ct_prime: 1.3333333333333333}
output: {sample_every: 1, progress_every: 10.0}
