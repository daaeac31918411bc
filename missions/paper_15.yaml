# Paper-sized case, 15 UAVs (d = 5 m, K = 30): antipodal swap through a shared centre on a 25 m circle.
name: paper_15
separation_m: 5.0
horizon: {steps: 30, dt_s: 1.0}
discretization: zoh
bounds_m: {min: [-40, -40, 0], max: [40, 40, 30]}
weights: {force: 1.0, goal_per_step: 0.1}
vehicle_defaults: {mass_kg: 1.0, max_speed_m_s: 4.0, max_force_n: 2.0}
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
planner: {tau0: 1.0, mu: 1.5, tau_max: 1.0e4, epsilon: 1.0e-3, max_iterations: 200, cuts: latest}
vehicles:
  - {id: uav1, start_m: [24.969, 1.249, 12], goal_m: [-24.969, -1.249, 12]}
  - {id: uav2, start_m: [22.302, 11.297, 12], goal_m: [-22.302, -11.297, 12]}
  - {id: uav3, start_m: [15.779, 19.391, 12], goal_m: [-15.779, -19.391, 12]}
  - {id: uav4, start_m: [6.527, 24.133, 12], goal_m: [-6.527, -24.133, 12]}
  - {id: uav5, start_m: [-3.853, 24.701, 12], goal_m: [3.853, -24.701, 12]}
  - {id: uav6, start_m: [-13.566, 20.999, 12], goal_m: [13.566, -20.999, 12]}
  - {id: uav7, start_m: [-20.935, 13.665, 12], goal_m: [20.935, -13.665, 12]}
  - {id: uav8, start_m: [-24.683, 3.969, 12], goal_m: [24.683, -3.969, 12]}
  - {id: uav9, start_m: [-24.163, -6.413, 12], goal_m: [24.163, 6.413, 12]}
  - {id: uav10, start_m: [-19.466, -15.687, 12], goal_m: [19.466, 15.687, 12]}
  - {id: uav11, start_m: [-11.402, -22.248, 12], goal_m: [11.402, 22.248, 12]}
  - {id: uav12, start_m: [-1.367, -24.963, 12], goal_m: [1.367, 24.963, 12]}
  - {id: uav13, start_m: [8.904, -23.361, 12], goal_m: [-8.904, 23.361, 12]}
  - {id: uav14, start_m: [17.636, -17.719, 12], goal_m: [-17.636, 17.719, 12]}
  - {id: uav15, start_m: [23.318, -9.014, 12], goal_m: [-23.318, 9.014, 12]}
