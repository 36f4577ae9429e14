# A second realisation (session 17): les_solver/examples/two_turbines_d8.yaml (C_T 0.787) on a
# precursor started from other random perturbations (inflow.precursor.seed 1), with the zero-yaw
# reference in the batch. Run with --batches probe (+-15, +-20 deg): how far the gain at the
# NREL 5MW's thrust moves from one inflow realisation to another (docs/validation.md, "The
# disc's thrust").
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 136, ny: 56, nz: 32}
time: {cfl: 0.5, spinup: 300.0, average: 2400.0, block: 300.0, target_se: 0.0025, min_blocks: 4,
       loss_sigma: 2.0, reference: batch}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.85
  fringe_end: 1.0
  precursor: {spinup: 3600.0, shift: 330.75, seed: 1}
  members: [{shift: 0.0}, {shift: 0.0, mirror: true}]
turbines:
  - {x: 378.0, y: 441.0, ct: 0.787}
  - {x: 1260.0, y: 441.0, ct: 0.787}
output: {sample_every: 1, progress_every: 30.0}
