# One drone, a static emitter 1.5 km away, the channel unknown (p0, the path-loss exponent and
# the noise scale are estimated), 15 minutes: the estimator's single-drone case (issue 14).
# The simulated channel is the paper mission's (p0 30 dBm, gamma 2.5, alpha 1, sigma0 0.13 dB);
# the estimator is told only guesses (p0 20 dBm ± 20, gamma 2.5 ± 0.5, sigma0 scale unknown).
name: single-static
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
duration_s: 900
vehicles:
  - {id: uav1, sysid: 1, connection: "udpout:127.0.0.1:14550", start_x_m: 0, start_y_m: 0, altitude_m: 100}
emitter:
  p0_dbm: unknown
  p0_guess_dbm: 20.0
  gamma: 2.5
  alpha: 1.0
  sigma0_db: 0.13
  rss_name: RSS
estimator:
  method: particle
  gamma: unknown
  sigma: unknown
  # the operator's prior: as likely static as moving; the static particles are moved by 6
  # Metropolis-Hastings steps a tick judged by every sample so far (against depletion)
  static_fraction: 0.5
  mcmc_steps: 6
planner:
  tick_s: 30
  horizon: 3
  decay: 0.8
  samples: 32
  optimizer: hpso
  particles: 40
  iterations: 60
  groups: 4
  seed: 1
predictor:
  method: cv
  window: 6
constraints:
  vmax_mps: 10.0
  dvmax_mps: 4.0
  dheading_max_deg: 90
  min_separation_m: 30
  comm_range_m: 5000
  geofence: [[-3000, -3000], [3000, -3000], [3000, 3000], [-3000, 3000]]
scenario:
  emitter_start: {x_m: 1200, y_m: 900, speed_mps: 0.0, heading_deg: 0}
  segments:
    - {mode: cv, duration_s: 900}
sim:
  speedup: 60
  rss_rate_hz: 1.0
  seed: 7
