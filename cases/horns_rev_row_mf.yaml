# Horns Rev row, multi-fidelity Gauss -> GCH with the paper's MF settings
# (100 LF + 12 HF initial, beta_HF = 0.5, gamma_LF = 8, lambda = 2 deg).
name: horns-rev-row-mf
seed: 0
farm:   # one row of Horns Rev: 10 NREL 5MW turbines in line, 7D = 882 m apart [m]
  turbine: nrel_5MW
  layout_x: [0.0, 882.0, 1764.0, 2646.0, 3528.0, 4410.0, 5292.0, 6174.0, 7056.0, 7938.0]
  layout_y: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
inflow: {wind_speed: 8.2, wind_direction: 270.0, turbulence_intensity: 0.086}   # westerly, along the row
controls: {turbines: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], yaw_bound: 40.0}
fidelities:   # lowest first
  - {name: gauss, evaluator: floris, wake_model: gauss, initial_points: 100, cost: 0.002}
  - {name: gch, evaluator: floris, wake_model: gch, initial_points: 12, cost: 0.002}
optimizer: {beta: 0.5, gamma: [8.0], tolerance_deg: 2.0, max_evaluations: {gauss: 600, gch: 150}}
