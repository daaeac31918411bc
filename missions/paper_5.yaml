# Paper-sized case, 5 UAVs (d = 5 m, K = 30): five crossing 3-D paths in a 50 m box (start/goal
# positions of an independent reference case); flown straight, three pairs collide.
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
  - {id: uav1, start_m: [-20.889, 21.528, 10.746], goal_m: [6.928, 16.74, 24.534]}
  - {id: uav2, start_m: [-16.888, -0.16, 19.337], goal_m: [-8, 22.23, 8.412]}
  - {id: uav3, start_m: [8.389, -0.19, 13.941], goal_m: [22.691, 12.209, 8.334]}
  - {id: uav4, start_m: [14.526, 16.595, 15.265], goal_m: [-23.881, 17.839, 20.846]}
  - {id: uav5, start_m: [22.07, -1.069, 16.339], goal_m: [-6.073, 0.93, 20.68]}
