# A city block: 12 UAVs cross between four buildings and a radio mast to the far side.
# Every vehicle keeps obstacle_clearance_m (3 m) from every building and the mast at every
# instant, and separation_m from every other vehicle.
name: city_block
separation_m: 4.0
horizon: {steps: 40, dt_s: 1.0}
discretization: zoh
bounds_m: {min: [-60, -60, 0], max: [60, 60, 40]}
weights: {force: 1.0, goal_per_step: 0.1}
vehicle_defaults: {mass_kg: 1.0, max_speed_m_s: 4.0, max_force_n: 2.0}
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
planner: {margin_m: 1.0}
obstacle_clearance_m: 3.0
obstacles:
  - {id: hall, box: {min_m: [8, 8, 0], max_m: [30, 24, 22]}}
  - {id: tower, box: {min_m: [-26, 10, 0], max_m: [-12, 24, 34]}, clearance_m: 4.0}
  - {id: depot, prism: {polygon_m: [[-30, -12], [-14, -10], [-12, -26], [-26, -30]], z_min_m: 0, z_max_m: 16}}
  - {id: annex, box: {min_m: [10, -26, 0], max_m: [26, -12, 26], yaw_deg: 15}}
  - {id: mast, cylinder: {center_m: [0, 0], radius_m: 0.6, z_min_m: 0, z_max_m: 38}}
vehicles:
  - {id: uav01, start_m: [49.578, 6.482, 8], goal_m: [-49.578, -6.482, 8]}
  - {id: uav02, start_m: [39.695, 30.402, 10], goal_m: [-39.695, -30.402, 10]}
  - {id: uav03, start_m: [19.176, 46.177, 12], goal_m: [-19.176, -46.177, 12]}
  - {id: uav04, start_m: [-6.482, 49.578, 8], goal_m: [6.482, -49.578, 8]}
  - {id: uav05, start_m: [-30.402, 39.695, 10], goal_m: [30.402, -39.695, 10]}
  - {id: uav06, start_m: [-46.177, 19.176, 12], goal_m: [46.177, -19.176, 12]}
  - {id: uav07, start_m: [-49.578, -6.482, 8], goal_m: [49.578, 6.482, 8]}
  - {id: uav08, start_m: [-39.695, -30.402, 10], goal_m: [39.695, 30.402, 10]}
  - {id: uav09, start_m: [-19.176, -46.177, 12], goal_m: [19.176, 46.177, 12]}
  - {id: uav10, start_m: [6.482, -49.578, 8], goal_m: [-6.482, 49.578, 8]}
  - {id: uav11, start_m: [30.402, -39.695, 10], goal_m: [-30.402, 39.695, 10]}
  - {id: uav12, start_m: [46.177, -19.176, 12], goal_m: [-46.177, 19.176, 12]}
