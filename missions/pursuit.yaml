# A regime where prediction can matter (issue 18): a vehicle on roads, 10-12 m/s, with a U-turn,
# a stop and a sharp turn, chased by five drones at up to 15 m/s. Every figure here is ours, not
# the paper's (its Section 6 scenario is missions/paper.yaml). At 15 s ticks the emitter moves
# 150-180 m per tick and turns 30-45 degrees per tick in its turns: inside the range the shipped
# networks were trained on (docs/prediction.md: turns of 8-60 degrees per tick, any speed and
# tick, since the windows are normalised), and far from the paper mission's 9 degrees per tick.
#
# RF as in the paper mission (p0 = 30 dBm, gamma = 2.5, alpha = 1, sigma0 = 0.13 dB), two RSS
# samples per second per drone (30 per tick).
name: pursuit
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
duration_s: 900
vehicles:
  - {id: uav1, sysid: 1, connection: "udpout:127.0.0.1:14550", start_x_m: 0, start_y_m: 0, altitude_m: 100}
  - {id: uav2, sysid: 2, connection: "udpout:127.0.0.1:14560", start_x_m: 50, start_y_m: 0, altitude_m: 100}
  - {id: uav3, sysid: 3, connection: "udpout:127.0.0.1:14570", start_x_m: 0, start_y_m: 50, altitude_m: 100}
  - {id: uav4, sysid: 4, connection: "udpout:127.0.0.1:14580", start_x_m: -50, start_y_m: 0, altitude_m: 100}
  - {id: uav5, sysid: 5, connection: "udpout:127.0.0.1:14590", start_x_m: 0, start_y_m: -50, altitude_m: 100}
emitter:
  p0_dbm: 30.0
  gamma: 2.5
  alpha: 1.0
  sigma0_db: 0.13
  rss_name: RSS
planner:
  tick_s: 15
  horizon: 5
  decay: 0.8
  samples: 64
  optimizer: hpso
  particles: 60
  iterations: 100
  groups: 6
  t_m: 3
  t_h: 9
  t_g: 30
  seed: 1
predictor:
  method: nn
  window: 12
estimator:
  # a vehicle: no share of static particles, faster manoeuvres than the default prior
  accel_sd_mps2: 0.5
  speed_sd_mps: 8.0
  vmax_mps: 20.0
constraints:
  vmax_mps: 15.0
  vmin_mps: 0.0
  dvmax_mps: 10.0
  dheading_max_deg: 120
  min_separation_m: 30
  comm_range_m: 5000
  obstacles:
    - {x_m: 1200, y_m: 600, radius_m: 120}
  obstacle_margin_m: 20
  geofence: [[-6000, -6000], [8000, -6000], [8000, 8000], [-6000, 8000]]
scenario:
  emitter_start: {x_m: 1500, y_m: 800, speed_mps: 10.0, heading_deg: 45}
  segments:
    - {mode: cv, duration_s: 150}
    - {mode: ct, duration_s: 90, turn_rate_dps: 2.0}        # a U-turn: 30 deg per tick
    - {mode: cv, duration_s: 90}
    - {mode: ca, duration_s: 30, accel_mps2: -1.0}          # brakes to a stop in 10 s, waits
    - {mode: ca, duration_s: 24, accel_mps2: 0.5}           # 0 -> 12 m/s
    - {mode: cv, duration_s: 120}
    - {mode: ct, duration_s: 60, turn_rate_dps: -3.0}       # 180 deg the other way: 45 per tick
    - {mode: cv, duration_s: 336}
sim:
  speedup: 30
  rss_rate_hz: 2.0
  seed: 7
