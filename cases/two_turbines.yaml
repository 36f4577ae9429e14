# Two NREL 5MW turbines 7D apart, single fidelity GCH (paper section 4.1, beta = 4).
name: two-turbines
seed: 0
farm: {turbine: nrel_5MW, layout_x: [0.0, 882.0], layout_y: [0.0, 0.0]}   # 7D apart [m]
inflow: {wind_speed: 8.2, wind_direction: 270.0, turbulence_intensity: 0.086}
controls: {turbines: [0], yaw_bound: 40.0}   # theta_1 optimised, theta_2 = 0
fidelities:
  - {name: gch, evaluator: floris, wake_model: gch, initial_points: 3, cost: 0.0015}
optimizer: {beta: 4.0, gamma: [], tolerance_deg: 0.5, max_evaluations: {gch: 60}}
