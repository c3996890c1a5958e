# missions/paper.yaml (the paper's Section 6 scenario, see there) flown through a realistic RF
# channel: scenario.channel preset realistic (docs/contracts.md §6.5) - spatially correlated
# log-normal shadowing of 6 dB with a 100 m decorrelation distance, a dipole receiving antenna in
# each drone's body frame (2 dB airframe loss behind), per-drone receiver offsets uniform in
# +-3 dB, 1 dB quantisation and a -110 dBm sensitivity floor (docs/channel.md: the figures beside
# the measured data).
#
# The paper's Section 6 scenario (Drones 2023, 7(4), 264): 60 one-minute ticks; the emitter moves
# CV for 0-20 min, CT for 20-40 min, CA for 40-60 min; five drones take off near (0, 0) with a
# speed limit of 200 m/min (3.33 m/s).
#
# RF defaults (not given by the paper; chosen as realistic): p0 = 30 dBm at 1 m (1 W EIRP),
# path-loss exponent 2.5 (open terrain, airborne receiver), alpha = 1 and sigma0 = 0.13 dB so
# that the RSS noise is sigma = 0.13*sqrt(d) = 4.1 dB at 1 km and 5.8 dB at 2 km.
name: paper-realistic
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
duration_s: 3600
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
  tick_s: 60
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
  # fixes kept for the predictor: the shipped networks use the last 6 until 12 are there,
  # then the 12-fix network (mode accuracy 88.9 % -> 96.9 % on realistic fixes, docs/prediction.md)
  window: 12
constraints:
  vmax_mps: 3.3333
  vmin_mps: 0.0
  dvmax_mps: 2.0
  dheading_max_deg: 90
  min_separation_m: 30
  comm_range_m: 3000
  obstacles:
    - {x_m: 900, y_m: 1100, radius_m: 150}
  obstacle_margin_m: 20
  geofence: [[-4000, -4000], [6000, -4000], [6000, 6000], [-4000, 6000]]
estimator:
  # the channel's statistics as an operator would take them from a survey of the area (the
  # realistic preset's figures, fitted to real data in docs/channel.md): samples taken within
  # ~100 m of each other share their shadowing and count as what their mean tells; each
  # drone's receiver has an unknown offset of a few dB (docs/estimation.md)
  shadowing_sd_db: 6
  shadowing_decorrelation_m: 100
  receiver_offset_sd_db: 3
scenario:
  emitter_start: {x_m: 2000, y_m: 1500, speed_mps: 1.5, heading_deg: 60}   # 90 m/min
  segments:
    - {mode: cv, duration_s: 1200}
    - {mode: ct, duration_s: 1200, turn_rate_dps: 0.15}      # 180 deg in 20 min
    - {mode: ca, duration_s: 1200, accel_mps2: 0.0008}       # 1.5 -> 2.46 m/s
  channel:
    preset: realistic
sim:
  speedup: 120
  rss_rate_hz: 1.0
  seed: 7
