# Reference scenario swap_N5 (paper's Euler model, K=30, d=5, dt=0.5 s), converted from the
# independent reference runs; used to cross-check objectives.
name: swap_N5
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
  start_m: [20.04974670628671, 0.011850211960172077, 15.032210884361884]
  goal_m: [-20.04974670628671, -0.011850211960172077, 14.967789115638116]
- id: uav2
  start_m: [6.134408385401568, 18.997252583038467, 14.969407105452865]
  goal_m: [-6.134408385401568, -18.997252583038467, 15.030592894547135]
- id: uav3
  start_m: [-16.167372864683117, 11.77247967554328, 15.02892198821941]
  goal_m: [16.167372864683117, -11.77247967554328, 14.97107801178059]
- id: uav4
  start_m: [-16.229019532449925, -11.75279330395835, 14.972798944455532]
  goal_m: [16.229019532449925, 11.75279330395835, 15.027201055544468]
- id: uav5
  start_m: [6.192665441355737, -18.964938844042557, 15.025433073218618]
  goal_m: [-6.192665441355737, 18.964938844042557, 14.974566926781382]
planner: {intersample: 'off'}
