# Paper-sized case, 10 UAVs (d = 5 m, K = 30): an eastbound and a northbound flow of five cross in a 28 m square at one altitude.
name: paper_10
separation_m: 5.0
horizon: {steps: 30, dt_s: 1.0}
discretization: zoh
bounds_m: {min: [-40, -40, 0], max: [40, 40, 30]}
weights: {force: 1.0, goal_per_step: 0.1}
vehicle_defaults: {mass_kg: 1.0, max_speed_m_s: 4.0, max_force_n: 2.0}
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
planner: {tau0: 1.0, mu: 1.5, tau_max: 1.0e4, epsilon: 1.0e-3, max_iterations: 200, cuts: latest}
vehicles:
  - {id: uav1, start_m: [-28, -14, 12], goal_m: [28, -14, 12]}
  - {id: uav2, start_m: [-28, -7, 12], goal_m: [28, -7, 12]}
  - {id: uav3, start_m: [-28, 0, 12], goal_m: [28, 0, 12]}
  - {id: uav4, start_m: [-28, 7, 12], goal_m: [28, 7, 12]}
  - {id: uav5, start_m: [-28, 14, 12], goal_m: [28, 14, 12]}
  - {id: uav6, start_m: [-14, -28, 12], goal_m: [-14, 28, 12]}
  - {id: uav7, start_m: [-7, -28, 12], goal_m: [-7, 28, 12]}
  - {id: uav8, start_m: [0, -28, 12], goal_m: [0, 28, 12]}
  - {id: uav9, start_m: [7, -28, 12], goal_m: [7, 28, 12]}
  - {id: uav10, start_m: [14, -28, 12], goal_m: [14, 28, 12]}
