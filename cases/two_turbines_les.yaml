# Two turbines, multi-fidelity GCH -> LES (paper: 6 LF + 3 HF, beta_HF = 1, gamma_LF = 8).
# The LES case is an id of the server's case registry (MFBO_LES_CASE_DIR: les_solver/examples
# by default), read by the LES worker when a run starts.
name: two-turbines-les
seed: 0
farm: {turbine: nrel_5MW, layout_x: [0.0, 882.0], layout_y: [0.0, 0.0]}   # 7D apart [m]
# The inflow is the one the LES level simulates, so that GCH models the same flow: the hub
# speed and TI of the D/8 precursor (bench/les_inflow_validation.py on precursor e419f7e5,
# content 76ba73b9; bench/records/inflow_d8_session17.json), not the paper's 8.2 m/s and 8.6 %,
# which the LES's inflow does not reach. GCH's gain here is steep in both: its optimum is
# 12.5 deg (+0.68 %) at the paper's inflow and 17.0 deg (+1.73 %) at this one, where the LES
# curve peaks at 17.6 deg; with the paper's inflow the MF study converged on GCH's 12.1 deg and
# measured +0.46 +- 0.12 points less in the LES than with this one (docs/validation.md, "The
# study at the NREL 5MW's thrust"). A precursor from another CPU or thread count is another
# realisation: measure it and set these two numbers to it.
inflow: {wind_speed: 8.066, wind_direction: 270.0, turbulence_intensity: 0.0813}
controls: {turbines: [0], yaw_bound: 40.0}   # theta_1 optimised, theta_2 = 0
fidelities:   # lowest first; cost in core-seconds per evaluation
  - {name: gch, evaluator: floris, wake_model: gch, initial_points: 6, cost: 0.0015}
  # HF level: D/8, float32 (the default launch template passes --dtype float32), the recorded
  # inflow and its mirror image as members; cost per evaluation from the measured 0.17 core-s
  # per member-step (docs/validation.md, item 5): 2 members x (300 + 1200 to 2400 s) / 0.6 s,
  # times 1.5 for the in-batch reference when a run holds one yaw set (the reference's mirrored
  # member is not simulated, les_solver/symmetry.py): 1300 to 2300 core-s
  - {name: les, evaluator: les, case: two_turbines_d8, initial_points: 3, cost: 2300.0, max_in_flight: 1}
optimizer: {beta: 1.0, gamma: [8.0], tolerance_deg: 0.5, max_evaluations: {les: 20}}
