# One row of Horns Rev at D/8 (15.75 m): the row of horns_rev_row.yaml (10 NREL 5MW discs 7D
# apart, 74D x 7D x 500 m, periodic in y) on the grid of the two-turbine HF level, so that one
# zero-yaw evaluation fits a working session on two CPU cores. dt follows the CFL number (0.5
# with RK3). The first disc's wake reaches the last disc about 1100 s after the start (63D at
# about 7 m/s), so the discs spin up for 1500 s before 1200 s of averaging. The precursor is
# the two-turbine D/8 case's (3600 s spin-up, periodic copy shifted by 21 cells), with this
# domain's fringe (the last 6D).
domain: {lx: 9324.0, ly: 882.0, lz: 500.0}
grid: {nx: 592, ny: 56, nz: 32}
time: {cfl: 0.5, spinup: 1500.0, average: 1200.0, block: 300.0}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.919
  fringe_end: 1.0
  precursor: {lx: 2142.0, nx: 136, spinup: 3600.0, shift: 330.75}
turbines:
  - {x: 252.0, y: 441.0}
  - {x: 1134.0, y: 441.0}
  - {x: 2016.0, y: 441.0}
  - {x: 2898.0, y: 441.0}
  - {x: 3780.0, y: 441.0}
  - {x: 4662.0, y: 441.0}
  - {x: 5544.0, y: 441.0}
  - {x: 6426.0, y: 441.0}
  - {x: 7308.0, y: 441.0}
  - {x: 8190.0, y: 441.0}
output: {sample_every: 1, progress_every: 60.0}
