# A small mission for the experiment tests: three drones, 30 s ticks, a CV -> CT -> CA emitter.
name: small
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
duration_s: 300
vehicles:
  - {id: uav1, sysid: 1, connection: "udpout:127.0.0.1:14550", start_x_m: 0, start_y_m: 0, altitude_m: 100}
  - {id: uav2, sysid: 2, connection: "udpout:127.0.0.1:14560", start_x_m: 60, start_y_m: 0, altitude_m: 100}
  - {id: uav3, sysid: 3, connection: "udpout:127.0.0.1:14570", start_x_m: 0, start_y_m: 60, altitude_m: 100}
emitter: {p0_dbm: 30.0, gamma: 2.5, alpha: 1.0, sigma0_db: 0.13, rss_name: RSS}
planner:
  tick_s: 30
  horizon: 3
  decay: 0.8
  samples: 16
  optimizer: hpso
  particles: 12
  iterations: 6
  groups: 3
  t_m: 3
  t_h: 9
  t_g: 30
  seed: 1
predictor: {method: nn, window: 6}
constraints:
  vmax_mps: 8.0
  vmin_mps: 0.0
  dvmax_mps: 4.0
  dheading_max_deg: 90
  min_separation_m: 30
  comm_range_m: 3000
  obstacles:
    - {x_m: 600, y_m: 500, radius_m: 80}
  obstacle_margin_m: 20
  geofence: [[-3000, -3000], [4000, -3000], [4000, 4000], [-3000, 4000]]
scenario:
  emitter_start: {x_m: 900, y_m: 700, speed_mps: 1.0, heading_deg: 120}
  segments:
    - {mode: cv, duration_s: 90}
    - {mode: ct, duration_s: 90, turn_rate_dps: 0.5}
    - {mode: ca, duration_s: 120, accel_mps2: 0.005}
sim: {speedup: 60, rss_rate_hz: 1.0, seed: 7}
