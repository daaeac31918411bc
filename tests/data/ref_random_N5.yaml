# Reference scenario random_N5 (paper's Euler model, K=30, d=5, dt=0.5 s), converted from the
# independent reference runs; used to cross-check objectives.
name: random_N5
separation_m: 5.0
horizon: {steps: 30, dt_s: 0.5}
discretization: euler
bounds_m:
  min: [-30.0, -30.0, 0.0]
  max: [30.0, 30.0, 30.0]
weights: {force: 1.0, goal_per_step: 0.01}
vehicle_defaults: {mass_kg: 1.0, max_speed_m_s: 5.0, max_force_n: 2.0}
vehicles:
- id: uav1
  start_m: [-20.889041, 21.528102, 10.745681]
  goal_m: [6.927902, 16.739636, 24.53444]
- id: uav2
  start_m: [-16.888265, -0.159767, 19.336543]
  goal_m: [-7.999816, 22.229601, 8.41175]
- id: uav3
  start_m: [8.389435, -0.190482, 13.941255]
  goal_m: [22.691228, 12.209378, 8.334284]
- id: uav4
  start_m: [14.525795, 16.595041, 15.265159]
  goal_m: [-23.881449, 17.838591, 20.845749]
- id: uav5
  start_m: [22.070482, -1.069258, 16.338599]
  goal_m: [-6.073274, 0.93013, 20.679866]
planner: {intersample: 'off'}
