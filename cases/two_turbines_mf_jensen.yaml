# Two turbines, multi-fidelity Jensen (Jimenez deflection) -> GCH, paper settings.
name: two-turbines-mf-jensen
seed: 0
farm: {turbine: nrel_5MW, layout_x: [0.0, 882.0], layout_y: [0.0, 0.0]}   # 7D apart [m]
inflow: {wind_speed: 8.2, wind_direction: 270.0, turbulence_intensity: 0.086}
controls: {turbines: [0], yaw_bound: 40.0}   # theta_1 optimised, theta_2 = 0
fidelities:   # lowest first
  - {name: jensen, evaluator: floris, wake_model: jensen, initial_points: 6, cost: 0.001}
  - {name: gch, evaluator: floris, wake_model: gch, initial_points: 3, cost: 0.0015}
optimizer: {beta: 1.0, gamma: [8.0], tolerance_deg: 0.5, max_evaluations: {jensen: 200, gch: 40}}
