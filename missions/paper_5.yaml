# Paper-sized case, 5 UAVs (d = 5 m, K = 30): antipodal swap through a shared centre on a 20 m circle.
name: paper_5
separation_m: 5.0
horizon: {steps: 30, dt_s: 1.0}
discretization: zoh
bounds_m: {min: [-40, -40, 0], max: [40, 40, 30]}
weights: {force: 1.0, goal_per_step: 0.1}
vehicle_defaults: {mass_kg: 1.0, max_speed_m_s: 4.0, max_force_n: 2.0}
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
planner: {tau0: 1.0, mu: 1.5, tau_max: 1.0e4, epsilon: 1.0e-3, max_iterations: 200, cuts: latest}
vehicles:
  - {id: uav1, start_m: [19.9, 1.997, 10], goal_m: [-19.9, -1.997, 10]}
  - {id: uav2, start_m: [4.251, 19.543, 10], goal_m: [-4.251, -19.543, 10]}
  - {id: uav3, start_m: [-17.273, 10.082, 10], goal_m: [17.273, -10.082, 10]}
  - {id: uav4, start_m: [-14.926, -13.312, 10], goal_m: [14.926, 13.312, 10]}
  - {id: uav5, start_m: [8.048, -18.309, 10], goal_m: [-8.048, 18.309, 10]}
