# A thrust probe (session 17): les_solver/examples/two_turbines_d8.yaml with the NREL 5MW's
# own thrust coefficient, C_T = 0.787 (FLORIS's turbine library at 8.0-8.2 m/s; the paper's
# Winc3d disc takes C_T from the turbine's table), in place of momentum theory's 0.75
# (C_T' = 1.47 against 4/3). Everything else as the HF case, on the same precursor (its key
# does not depend on the turbines), with the zero-yaw reference in the batch. It asks whether
# the thrust is part of the gap between the D/8 gain curve (+0.40 % at 12.5-15 deg) and the
# paper's LES (+0.9 to +1.5 % at 17.7-19.1 deg); run with --batches probe (+-15, +-20 deg).
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 136, ny: 56, nz: 32}
time: {cfl: 0.5, spinup: 300.0, average: 2400.0, block: 300.0, target_se: 0.0025, min_blocks: 4,
       loss_sigma: 2.0, reference: batch}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.85
  fringe_end: 1.0
  precursor: {spinup: 3600.0, shift: 330.75}
  members: [{shift: 0.0}, {shift: 0.0, mirror: true}]
turbines:
  - {x: 378.0, y: 441.0, ct: 0.787}
  - {x: 1260.0, y: 441.0, ct: 0.787}
output: {sample_every: 1, progress_every: 30.0}
