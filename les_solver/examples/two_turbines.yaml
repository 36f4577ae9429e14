# The paper's two-turbine case (Mole & Laizet, section 4.1): NREL 5MW turbines 7D apart in a
# neutral ABL (u* = 0.442 m/s, delta = 504 m, z0 = 0.05 m; about 8.2 m/s and 8.6 % TI at hub).
# Domain 17D x 7D x 500 m (x streamwise, y spanwise, z vertical) at D/10 = 12.6 m,
# dt = 0.2 s, two hours of averaging after the spin-up.
domain: {lx: 2142.0, ly: 882.0, lz: 500.0}
grid: {nx: 170, ny: 70, nz: 40}
time: {dt: 0.2, spinup: 1200.0, average: 7200.0}
physics: {sgs: smagorinsky, cs: 0.14, wall_damping_n: 3.0, z0: 0.05, ustar: 0.442, delta: 504.0}
inflow:
  kind: precursor
  fringe_start: 0.85
  fringe_end: 1.0
  precursor: {spinup: 14400.0}
turbines:
  - {x: 378.0, y: 441.0, hub_height: 90.0, diameter: 126.0, ct: 0.75}   # 3D from the inlet
  - {x: 1260.0, y: 441.0, hub_height: 90.0, diameter: 126.0, ct: 0.75}  # 7D downstream
output: {sample_every: 5, progress_every: 30.0}
