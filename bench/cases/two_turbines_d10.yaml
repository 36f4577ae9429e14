# A resolution probe (session 16): les_solver/examples/two_turbines_d8.yaml at the paper's
# resolution, D/10 (12.6 m; the paper's Winc3d runs are at D/10), on its own precursor, with
# the zero-yaw reference in the batch (no stored reference at this resolution yet) and the
# same stopping rule (paired SE 0.25 % of P0 after at least 4 blocks of 300 s, cap 2400 s).
# The same domain, turbines, ABL forcing and members; the precursor's shifted-periodic copy
# moves by 26 cells (327.6 m; 21 cells, 330.75 m, at D/8). It asks whether the gap between
# the D/8 gain curve (peak +0.40 % at 12.5-15 deg) and the paper's LES (+0.9 to +1.5 % at
# 17.7-19.1 deg) closes at the paper's grid (docs/validation.md, item 5: it does not; +0.43 %
# at 15 deg). Cost, measured on 2 ranks (session 16): the precursor 1621 s of wall (D/8: about
# 780 s), the probe batch to the cap 4628 s (1.95x the cells of D/8, 1.17x the steps).
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 170, ny: 70, nz: 40}
time: {cfl: 0.5, spinup: 300.0, average: 2400.0, block: 300.0, target_se: 0.0025, min_blocks: 4,
       loss_sigma: 2.0, reference: batch}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.85
  fringe_end: 1.0
  precursor: {spinup: 3600.0, shift: 327.6}
  members: [{shift: 0.0}, {shift: 0.0, mirror: true}]
turbines:
  - {x: 378.0, y: 441.0, ct: 0.75}
  - {x: 1260.0, y: 441.0, ct: 0.75}
output: {sample_every: 1, progress_every: 30.0}
