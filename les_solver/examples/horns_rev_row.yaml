# One row of Horns Rev (10 NREL 5MW turbines 7D apart, westerly wind; paper section 4.2).
# Domain 74D x 7D x 500 m at D/10, periodic in y; the fringe (the last 6D) feeds the inflow.
# On ranks: nz = 40 z cells allow at most 20 z-slab ranks (mpirun -n 20 or fewer).
domain: {lx: 9324.0, ly: 882.0, lz: 500.0}
grid: {nx: 740, ny: 70, nz: 40}
time: {dt: 0.2, spinup: 2400.0, average: 7200.0}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.919
  fringe_end: 1.0
  precursor: {lx: 2142.0, nx: 170, spinup: 14400.0}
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
output: {sample_every: 5, progress_every: 30.0}
