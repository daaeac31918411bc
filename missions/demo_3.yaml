# Quick demo: three UAVs swap to the antipodes of a 15 m circle, meeting in the centre if flown straight.
name: demo_3
separation_m: 5.0
horizon: {steps: 20, dt_s: 1.0}
discretization: zoh
bounds_m: {min: [-40, -40, 0], max: [40, 40, 30]}
weights: {force: 1.0, goal_per_step: 0.1}
vehicle_defaults: {mass_kg: 1.0, max_speed_m_s: 4.0, max_force_n: 2.0}
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
# margin_m: plan 1 m of extra clearance, room for tracking error when streamed and for the
# timing a waypoint mission gives up; every check still uses separation_m.
planner: {tau0: 1.0, mu: 1.5, tau_max: 1.0e4, epsilon: 1.0e-3, max_iterations: 200, cuts: latest, margin_m: 1.0}
vehicles:
  - {id: uav1, start_m: [14.33, 4.433, 10], goal_m: [-14.33, -4.433, 10]}
  - {id: uav2, start_m: [-11.004, 10.194, 10], goal_m: [11.004, -10.194, 10]}
  - {id: uav3, start_m: [-3.326, -14.627, 10], goal_m: [3.326, 14.627, 10]}
