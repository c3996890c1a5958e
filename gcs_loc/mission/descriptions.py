"""What each key of a mission file means: the descriptions of the JSON Schema that
``gcs-loc validate --schema`` prints (an editor's hover help; ``docs/contracts.md`` §6.2).

Kept beside the models rather than in them so that a model stays one line per key; a test
checks that every key of every model has its sentence here.
"""

from __future__ import annotations

from typing import Any

__all__ = ["FIELD_DESCRIPTIONS", "describe_schema"]

#: model name -> key -> one sentence (units in the key names are SI unless they say otherwise)
FIELD_DESCRIPTIONS: dict[str, dict[str, str]] = {
    "Mission": {
        "name": "Mission name: letters, digits and _.- (at most 64); names the output folder.",
        "origin": "Origin of the local East-North-Up frame (x east, y north, metres).",
        "vehicles": "The drones, 1 to 250, each with a unique id and MAVLink system id.",
        "emitter": "Path-loss model of the emitter's signal.",
        "planner": "MPC planner: tick, horizon, objective and optimiser settings.",
        "predictor": "Target-motion predictor used by the planner.",
        "estimator": "The emitter estimator: particle filter (default), ml-kalman or ml-imm, and what "
                     "of the channel it learns.",
        "constraints": "Motion, separation, communication, obstacle and geofence limits.",
        "duration_s": "Mission length in seconds of vehicle time; round(duration_s / tick_s) "
                      "ticks, at least 1.",
        "scenario": "The simulated emitter's motion (gcs-loc sim, sitl-sim, validate --crlb).",
        "sim": "Settings of the built-in SITL swarm of gcs-loc sim.",
        "safety": "Pre-flight checks and the return home.",
        "signing_key": "MAVLink 2 signing key: 64 hex digits, or the path of a file holding "
                       "them or the 32 raw bytes.",
    },
    "Estimator": {
        "method": "particle: Rao-Blackwellised particle filter that learns the channel "
                  "(default); ml-kalman: per-tick ML fix + constant-velocity Kalman (baseline); "
                  "ml-imm: per-tick ML fix + IMM-EKF over CV/CA/CT (the paper's IMM-EKF, "
                  "baseline).",
        "particles": "Particles of the filter, N.",
        "gamma": "known: emitter.gamma is the path-loss exponent; unknown: it is estimated "
                 "around it.",
        "gamma_sd": "Prior sd of the path-loss exponent when gamma is unknown.",
        "sigma": "known: emitter.sigma0_db is the noise; unknown: its scale is estimated.",
        "p0_sd_db": "Prior sd of p0 (dB) around emitter.p0_guess_dbm when p0_dbm is unknown.",
        "receiver_offset_sd_db": "Prior sd of each drone's receiver offset, dB; 0: "
                                 "calibrated receivers.",
        "shadowing_sd_db": "Sd of the log-normal shadowing that samples taken close together "
                           "share, dB; 0: every sample's noise is independent.",
        "shadowing_decorrelation_m": "Distance over which the shadowing decorrelates "
                                     "(exp(-distance/this)), m.",
        "accel_sd_mps2": "White-acceleration sd of the emitter's motion model, m/s^2.",
        "vmax_mps": "Speed cap of the emitter, m/s.",
        "speed_sd_mps": "Prior sd of each component of the emitter's velocity, m/s.",
        "static_fraction": "Prior probability that the emitter does not move (0..1).",
        "mcmc_steps": "Metropolis-Hastings moves of the static particles after each tick, "
                      "judged by every sample so far (0: none; resample-move).",
        "n_eff_max": "A group of one drone's consecutive samples counts as at most this many "
                     "independent samples (correlated shadowing); none: all count.",
        "region": "Polygon [[x_m, y_m], ...] where the emitter may be (the prior); default the "
                  "geofence.",
        "region_margin_m": "Without region and geofence: a square this far around the drones' "
                           "starts, m.",
        "plan_on": "posterior: the planner's target samples carry the posterior's spread; "
                   "track: the predictor's samples alone.",
        "seed": "Seed of the filter's own random stream.",
    },
    "Channel": {
        "preset": "off or realistic (6 dB / 100 m shadowing, dipole, ±3 dB offsets, 1 dB "
                  "steps, -110 dBm floor); explicit keys override it.",
        "carrier_hz": "Carrier frequency, Hz (two-ray ground reflection, fading).",
        "shadowing": "Spatially correlated log-normal shadowing.",
        "fading": "Small-scale Rician fading.",
        "antenna": "The drones' antenna gain pattern in their body frame.",
        "two_ray": "Ground-reflection (two-ray) propagation.",
        "receiver": "Imperfect receivers: offsets, quantisation, floor, dropouts.",
        "interferer": "A second, stationary emitter on the same channel.",
    },
    "Shadowing": {
        "sigma_db": "Shadowing standard deviation, dB.",
        "decorrelation_m": "Distance over which the shadowing correlation falls to 1/e, m.",
        "sinusoids": "Sinusoids summed to draw the random field.",
    },
    "Fading": {
        "k_factor": "Rician K factor (linear; 0: Rayleigh).",
        "environment_speed_mps": "Speed of the scatterers, m/s (coherence of a hovering drone).",
    },
    "Antenna": {
        "pattern": "isotropic, dipole or patch.",
        "boresight": "forward or down (the patch's main direction in the body frame).",
        "front_to_back_db": "Patch front-to-back ratio, dB.",
        "rear_loss_db": "Airframe loss when the emitter is behind the drone, dB.",
    },
    "TwoRay": {
        "emitter_height_m": "Emitter antenna height above the ground, m.",
        "reflection": "Ground reflection coefficient, -1..1.",
    },
    "Receiver": {
        "offset_db": "Each drone's receiver offset is drawn uniform in ±offset_db, dB.",
        "quantisation_db": "Readings are rounded to this step, dB (0: none).",
        "sensitivity_dbm": "No sample below this power is received, dBm.",
        "dropout_prob": "Probability that a sample is lost.",
    },
    "Interferer": {
        "x_m": "East position of the interferer, m.",
        "y_m": "North position of the interferer, m.",
        "p0_dbm": "Interferer power at 1 m, dBm.",
        "gamma": "Interferer path-loss exponent.",
    },
    "Safety": {
        "min_battery_pct": "A drone with less battery (%) is refused before arming.",
        "max_start_distance_m": "A drone further than this from its mission start is refused "
                                "before arming, m.",
        "return_stagger_m": "Return altitudes are staggered by this per drone, m, so no two "
                            "drones fly home at one height (default: min_separation_m for "
                            "two or more drones; 0: each returns at its own altitude).",
        "return_battery_pct": "A drone below this battery (%) leaves the plan and returns "
                              "alone (0: only the vehicle's own failsafe).",
    },
    "Origin": {
        "lat_deg": "Latitude of the origin, degrees (WGS-84).",
        "lon_deg": "Longitude of the origin, degrees (WGS-84).",
        "alt_m": "Altitude of the origin above mean sea level, metres.",
    },
    "Vehicle": {
        "id": "The drone's name in messages and outputs (letters, digits, _.-).",
        "sysid": "MAVLink system id, 1..254 (255 is the ground station).",
        "connection": "pymavlink connection string: udpin:HOST:PORT, udpout:HOST:PORT, "
                      "tcp:HOST:PORT or /dev/ttyUSB0[,BAUD].",
        "start_x_m": "Start position east of the origin, metres.",
        "start_y_m": "Start position north of the origin, metres.",
        "altitude_m": "Flight altitude above home, metres.",
    },
    "Emitter": {
        "p0_dbm": "Received power at 1 m, dBm, or 'unknown' to estimate it.",
        "p0_guess_dbm": "Starting guess of p0 when p0_dbm is 'unknown', dBm.",
        "gamma": "Path-loss exponent.",
        "alpha": "Exponent of the distance in the noise variance sigma0^2 * d^alpha.",
        "sigma0_db": "Noise standard deviation at 1 m, dB.",
        "rss_name": "NAMED_VALUE_FLOAT name that carries the RSS, 1 to 10 characters.",
        "rss_min_dbm": "Lowest plausible RSS, dBm; below it a sample is rejected.",
        "rss_max_dbm": "Highest plausible RSS, dBm; above it a sample is rejected.",
    },
    "Planner": {
        "kind": "mpc (the paper's trajectory optimisation) or ring (baseline: step towards the "
                "ideal static configuration around the prediction, no optimisation).",
        "ring_radius_m": "ring: radius of the configuration, m; default h*sqrt(2/(2+alpha)) at "
                         "the drones' mean altitude.",
        "tick_s": "Planning tick, seconds of vehicle time.",
        "horizon": "Planning horizon, ticks.",
        "decay": "Weight of each further step of the horizon (0 < decay <= 1).",
        "objective": "a-criterion (the paper's: each step's CRLB from that step's samples "
                     "alone), posterior (the CRLB of the information gathered so far plus "
                     "the plan's: a step is worth what it adds) or new-places (posterior, "
                     "with places near where samples were taken worth only what the "
                     "estimator's correlated shadowing leaves of them).",
        "prior_decay": "posterior: a tick-old place's samples count this fraction of their "
                       "information (0 < prior_decay <= 1; below 1 for a moving emitter).",
        "samples": "Predicted emitter samples per horizon step.",
        "optimizer": "Optimiser: hpso, pso, ipso or hpso8020.",
        "particles": "Swarm size of the optimiser.",
        "iterations": "Optimiser iterations per tick.",
        "groups": "HPSO groups (at most particles).",
        "t_m": "HPSO: iterations between refreshes of each group's best.",
        "t_h": "HPSO: iterations between refreshes of the best of the groups' bests.",
        "t_g": "HPSO: iterations between regroupings.",
        "seed": "Seed of the ground station's random stream.",
    },
    "Predictor": {
        "method": "nn (the CNN+RNN), imm, cv, or last-fix (no prediction: the last fix held "
                  "over the horizon, a baseline).",
        "weights": "Weights file of nn (from gcs-loc train); default the shipped weights.",
        "window": "Fixes kept and given to the predictor.",
    },
    "Obstacle": {
        "x_m": "Centre east of the origin, metres.",
        "y_m": "Centre north of the origin, metres.",
        "radius_m": "Radius of the no-fly circle, metres.",
    },
    "Constraints": {
        "vmax_mps": "Highest ground speed, m/s (also sent to the autopilots).",
        "vmin_mps": "Lowest ground speed, m/s.",
        "dvmax_mps": "Largest change of velocity per tick, m/s.",
        "dheading_max_deg": "Largest heading change per tick, degrees.",
        "min_separation_m": "Smallest distance between two drones, metres.",
        "comm_range_m": "Communication range between drones, metres.",
        "comm_mode": "any: each drone within range of another; connected: the swarm a "
                     "connected graph.",
        "standoff_m": "Smallest distance to the emitter estimate, metres.",
        "obstacle_margin_m": "Margin kept around every obstacle, metres.",
        "obstacles": "Circular no-fly zones in the local frame.",
        "geofence": "Polygon [[x, y], ...] in the local frame (3 to 1000 vertices, simple) that "
                    "the drones stay in.",
    },
    "EmitterStart": {
        "x_m": "Start east of the origin, metres.",
        "y_m": "Start north of the origin, metres.",
        "speed_mps": "Initial speed, m/s.",
        "heading_deg": "Initial compass heading, degrees (0 north, 90 east).",
    },
    "Segment": {
        "mode": "cv (constant velocity), ct (constant turn) or ca (constant acceleration).",
        "duration_s": "Length of the segment, seconds.",
        "turn_rate_dps": "Turn rate of a ct segment, degrees/s (positive clockwise).",
        "accel_mps2": "Acceleration of a ca segment, m/s^2.",
    },
    "Scenario": {
        "emitter_start": "Where the emitter starts and how it moves at first.",
        "segments": "Motion segments in order; after the last, constant velocity.",
        "channel": "The simulated RF channel (shadowing, fading, antenna, receivers); off by "
                   "default.",
    },
    "SimSettings": {
        "speedup": "How much faster than real time the built-in swarm runs.",
        "rss_rate_hz": "RSS samples per second per drone.",
        "seed": "Seed of the swarm's noise.",
    },
}


def describe_schema(schema: dict[str, Any], root: str = "Mission") -> dict[str, Any]:
    """Add each key's sentence as its ``description`` in a pydantic JSON Schema (in place).

    Parameters
    ----------
    schema : dict
        ``Mission.model_json_schema()``: the root model's ``properties`` and ``$defs``.
    root : str
        The root model's name.

    Returns
    -------
    dict
        ``schema``.
    """
    models = {root: schema, **schema.get("$defs", {})}
    for name, model in models.items():
        for key, prop in model.get("properties", {}).items():
            text = FIELD_DESCRIPTIONS.get(name, {}).get(key)
            if text is not None:
                prop.setdefault("description", text)
    return schema
