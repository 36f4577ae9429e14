# A seconds-long case for tests and for the service's LES worker test: two turbines in a
# uniform inflow on a 24 x 8 x 8 grid (D/2). Physically meaningless, structurally complete.
domain: {lx: 1512.0, ly: 504.0, lz: 504.0}
grid: {nx: 24, ny: 8, nz: 8}
time: {dt: 2.0, spinup: 20.0, average: 20.0}
physics: {sgs: smagorinsky, bottom: slip}
inflow: {kind: uniform, speed: 8.0}
turbines:
  - {x: 252.0, y: 252.0, hub_height: 252.0}
  - {x: 756.0, y: 252.0, hub_height: 252.0}
output: {sample_every: 1, progress_every: 5.0}
