# The two-turbine case at D/8 (15.75 m): the high-fidelity LES level of the two-turbine study
# on a CPU (run it with --dtype float32), between the coarse D/5 case and the paper's D/10.
# dt follows the CFL number (0.5 with RK3; about 0.55 s here). Every yaw set runs on two inflow
# members, the recorded planes and their mirror image (y -> ly - y, v -> -v): for this layout,
# symmetric about y = ly / 2, the mirrored member at +theta is the recorded inflow at -theta, so
# +theta and -theta see one ensemble and a lateral gust's effect on the steered wake cancels in
# the pair (antithetic members; docs/validation.md, item 5). The turbines spin up for 300 s (the
# upstream wake reaches the second disc after about 130 s, the fringe after about 200 s), and
# averaging stops once
# the paired standard error of every gain is below 0.25 % of the zero-yaw farm power, after at
# least 4 blocks of 300 s, or after 2400 s; a set more than 2 paired SEs below zero yaw counts as
# converged (loss_sigma: it is no candidate, and a cap-long run would only pin down how bad it
# is). The precursor's periodic copy is shifted in span by
# 21 cells (Munters et al. 2016), so the ABL's streaks do not lock in place
# (docs/validation.md, item 5). The zero-yaw reference every gain is paired with is simulated
# once per precursor, to the cap, and stored beside it (time.reference: cached): a one-set run
# then simulates its set's 2 members instead of 3, and zero yaw alone costs nothing
# (les_solver/reference.py; bench/les_reference_cache.py measures it against the batch's own).
# The discs have the NREL 5MW's thrust at the hub speed, C_T = 0.787 (FLORIS's turbine
# library at 8.0-8.2 m/s, the table the FLORIS levels of a study use), not momentum theory's
# 0.75: the gain is a small difference of two large terms and moves by +0.63 points at 15 deg
# and +1.03 at 20 deg between the two on one inflow (docs/validation.md, "The disc's thrust").
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 136, ny: 56, nz: 32}
time: {cfl: 0.5, spinup: 300.0, average: 2400.0, block: 300.0, target_se: 0.0025, min_blocks: 4,
       loss_sigma: 2.0, reference: cached}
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
