"""The RF channel's components (sitl_sim.channel): statistics, known values, seeds, configuration.

Unit tests: no sockets but for the world test, which opens unbound UDP sockets and sends nothing.
"""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from gcs_loc.mission.channel import Channel as MissionChannel
from gcs_loc.mission.models import Scenario as MissionScenario
from gcs_loc.rss import LogDistanceRssModel
from sitl_sim import RfConfig, Scenario, SitlConfigError, SwarmConfig, VehicleConfig
from sitl_sim.channel import (
    PRESETS,
    AntennaConfig,
    AntennaPattern,
    Channel,
    ChannelConfig,
    FadingConfig,
    Interferer,
    InterfererConfig,
    Receiver,
    ReceiverConfig,
    RicianFading,
    ShadowingConfig,
    ShadowingField,
    TwoRayConfig,
    TwoRayGround,
    attitude_from_accel,
    body_frame_angles,
)
from sitl_sim.physics import PointMassSwarmModel
from sitl_sim.runner import SwarmWorld


def _gen(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(seed))


# -- shadowing ---------------------------------------------------------------------------------
def _shadow_stats(sigma_db: float, dc_m: float, lags_m: tuple[float, ...], fields: int = 6,
                  points: int = 1500) -> tuple[float, float, list[float]]:
    cfg = ShadowingConfig(sigma_db=sigma_db, decorrelation_m=dc_m)
    means, sds, corr = [], [], np.zeros(len(lags_m))
    for seed in range(fields):
        f = ShadowingField(cfg, _gen(seed))
        pr = _gen(1000 + seed)
        x = pr.uniform(-250 * dc_m, 250 * dc_m, (points, 2))
        th = pr.uniform(0.0, 2.0 * np.pi, points)
        u = np.stack([np.cos(th), np.sin(th)], axis=-1)
        s0 = f.at(x)
        means.append(s0.mean())
        sds.append(s0.std())
        for j, r in enumerate(lags_m):
            s1 = s0 if r == 0.0 else f.at(x + r * u)
            corr[j] += np.mean(s0 * s1) / sigma_db**2 / fields
    return float(np.mean(means)), float(np.mean(sds)), corr.tolist()


# Tolerances: about 3 standard errors of these estimators over 6 fields of 1500 point pairs
# (one field's correlation estimate at d_c scatters by ~0.045, at 3 d_c by ~0.03).
def test_shadowing_mean_sigma_and_exponential_correlation():
    mean, sd, (c0, c1, c3) = _shadow_stats(6.0, 100.0, (0.0, 100.0, 300.0))
    assert abs(mean) < 0.3
    assert sd == pytest.approx(6.0, rel=0.05)
    assert c0 == pytest.approx(1.0, abs=0.05)
    assert c1 == pytest.approx(math.exp(-1.0), abs=0.06)
    assert c3 == pytest.approx(math.exp(-3.0), abs=0.04)


def test_shadowing_scales_with_its_decorrelation_distance():
    _, sd, (c1, c3) = _shadow_stats(3.0, 20.0, (20.0, 60.0))
    assert sd == pytest.approx(3.0, rel=0.05)
    assert c1 == pytest.approx(math.exp(-1.0), abs=0.06)
    assert c3 == pytest.approx(math.exp(-3.0), abs=0.04)


def test_shadowing_is_gaussian_and_the_same_for_drones_at_the_same_place():
    f = ShadowingField(ShadowingConfig(6.0, 100.0), _gen(3))
    x = _gen(4).uniform(-50_000, 50_000, (3000, 2))
    s = f.at(x)
    assert stats.kstest(s / 6.0, "norm").pvalue > 0.01
    same = np.array([[120.0, -40.0], [120.0, -40.0], [121.0, -40.0]])
    v = f.at(same)
    assert v[0] == v[1]
    assert abs(v[2] - v[0]) < 2.0       # 1 m apart: correlation 0.99


# -- fading ------------------------------------------------------------------------------------
@pytest.mark.parametrize("k_factor", [0.0, 4.0, 10.0])
def test_fading_envelope_is_rician(k_factor):
    fad = RicianFading(FadingConfig(k_factor=k_factor), 462.7e6, 4000, _gen(5))
    env = np.concatenate([fad.envelope(10.0 * k, np.full(4000, 20.0)) for k in range(3)])
    nu, sig = math.sqrt(k_factor / (k_factor + 1)), math.sqrt(0.5 / (k_factor + 1))
    assert stats.kstest(env, stats.rice(b=nu / sig, scale=sig).cdf).pvalue > 0.01
    assert np.mean(env**2) == pytest.approx(1.0, rel=0.03)
    # a wrong K is told apart
    wrong = k_factor + 3.0
    nu, sig = math.sqrt(wrong / (wrong + 1)), math.sqrt(0.5 / (wrong + 1))
    assert stats.kstest(env, stats.rice(b=nu / sig, scale=sig).cdf).pvalue < 1e-6


def test_fading_coherence_follows_speed():
    fad = RicianFading(FadingConfig(k_factor=0.0), 462.7e6, 20000, _gen(6))
    v = np.full(20000, 5.0)
    tc = float(fad.coherence_time_s(v)[0])
    assert tc == pytest.approx(0.423 * 299_792_458.0 / (462.7e6 * 5.0))
    fad.envelope(0.0, v)
    z0 = fad.z.copy()
    fad.envelope(tc, v)                  # one coherence time later: correlation 0.5
    rho = np.real(np.mean(np.conj(z0) * fad.z))
    assert rho == pytest.approx(0.5, abs=0.03)
    # hovering: the environment's 0.01 m/s sets T_c (~27 s), so 1 s later z has barely moved
    slow = RicianFading(FadingConfig(k_factor=0.0, environment_speed_mps=0.01), 462.7e6, 20000,
                        _gen(7))
    tc_slow = float(slow.coherence_time_s(np.zeros(1))[0])
    assert tc_slow == pytest.approx(0.423 * 299_792_458.0 / (462.7e6 * 0.01))
    slow.envelope(0.0, np.zeros(20000))
    z0 = slow.z.copy()
    slow.envelope(1.0, np.zeros(20000))
    rho = np.real(np.mean(np.conj(z0) * slow.z))
    assert rho == pytest.approx(0.5 ** (1.0 / tc_slow), abs=0.01)
    assert rho > 0.95


# -- antenna -----------------------------------------------------------------------------------
def test_dipole_and_patch_gains_at_known_angles():
    dip = AntennaPattern(AntennaConfig(pattern="dipole"))
    # FRD unit vectors: ahead (broadside), 45 deg below the horizon, straight down (the axis)
    b = np.array([[1.0, 0, 0], [math.sqrt(0.5), 0, math.sqrt(0.5)], [0, 0, 1.0]])
    g = dip.gain_db(b)
    expect45 = 20 * math.log10(math.cos(math.pi / 2 * math.sqrt(0.5)) / math.sqrt(0.5))
    assert g[0] == pytest.approx(0.0, abs=1e-9)
    assert g[1] == pytest.approx(expect45, abs=1e-9)
    assert expect45 == pytest.approx(-4.04, abs=0.01)
    assert g[2] == -40.0
    patch = AntennaPattern(AntennaConfig(pattern="patch", front_to_back_db=20.0))
    b = np.array([[1.0, 0, 0], [0.5, math.sqrt(0.75), 0], [-1.0, 0, 0]])
    assert patch.gain_db(b) == pytest.approx([0.0, 20 * math.log10(0.5), -20.0])
    down = AntennaPattern(AntennaConfig(pattern="patch", boresight="down"))
    assert down.gain_db(np.array([[0, 0, 1.0]])) == pytest.approx([0.0])
    rear = AntennaPattern(AntennaConfig(pattern="isotropic", rear_loss_db=4.0))
    assert rear.gain_db(np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]])) == pytest.approx(
        [0.0, -2.0, -4.0])


def test_body_frame_follows_heading_and_attitude():
    # heading east (yaw 90 deg): an emitter to the east is ahead, one to the north is on the left
    los = np.array([[100.0, 0.0, 0.0], [0.0, 100.0, 0.0]])
    b = body_frame_angles(los, np.zeros(2), np.zeros(2), np.full(2, math.pi / 2))
    assert b == pytest.approx(np.array([[1.0, 0, 0], [0, -1.0, 0]]), abs=1e-12)
    # nose up 30 deg, heading north: an emitter on the horizon ahead is 30 deg below the nose
    b = body_frame_angles(np.array([[0.0, 100.0, 0.0]]), np.zeros(1), np.radians([30.0]),
                          np.zeros(1))
    assert b[0] == pytest.approx([math.cos(math.radians(30)), 0.0, math.sin(math.radians(30))])
    # rolled right wing down 90 deg, heading north: the right wing points at the ground and the
    # belly to the west, so an emitter to the east lies along the body's up axis and one below
    # along its right wing
    b = body_frame_angles(np.array([[100.0, 0.0, 0.0], [0.0, 0.0, -50.0]]), np.radians([90.0] * 2),
                          np.zeros(2), np.zeros(2))
    assert b == pytest.approx(np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), abs=1e-12)


def test_attitude_matches_what_the_vehicles_report():
    m = PointMassSwarmModel(np.zeros((5, 2)), [10] * 5, [3] * 5, [2] * 5, [1] * 5, [1e4] * 5,
                            [10] * 5)
    rng = _gen(8)
    m.acc_mps2 = rng.normal(0.0, 3.0, (5, 3))
    m.yaw_rad = rng.uniform(-math.pi, math.pi, 5)
    roll, pitch = attitude_from_accel(m.acc_mps2, m.yaw_rad)
    for i in range(5):
        r, p, _ = m.attitude(i)
        assert (roll[i], pitch[i]) == pytest.approx((r, p))


# -- two-ray, interferer, receiver --------------------------------------------------------------
def test_two_ray_matches_the_closed_form():
    lam = 299_792_458.0 / 462.7e6
    tr = TwoRayGround(TwoRayConfig(emitter_height_m=2.0, reflection=-1.0), 462.7e6)
    r = np.array([50.0, 400.0, 3000.0])
    h = np.full(3, 100.0)
    d_los, d_ref = np.hypot(r, 98.0), np.hypot(r, 102.0)
    dphi = 2 * np.pi * (d_ref - d_los) / lam
    expect = 20 * np.log10(np.abs(1 - d_los / d_ref * np.exp(-1j * dphi)))
    assert tr.gain_db(r, h) == pytest.approx(np.maximum(expect, -40.0))
    # far beyond the break-over distance: the 2 sin(2 pi h_t h_r / (lam d)) asymptote
    far = float(tr.gain_db(np.array([20_000.0]), np.array([100.0]))[0])
    assert far == pytest.approx(20 * math.log10(2 * math.sin(2 * math.pi * 200 / (lam * 20_000))),
                                abs=0.1)
    flat = TwoRayGround(TwoRayConfig(reflection=0.0), 462.7e6)
    assert flat.gain_db(r, h) == pytest.approx(np.zeros(3))


def test_interferer_adds_power():
    itf = Interferer(InterfererConfig(x_m=0.0, y_m=0.0, p0_dbm=20.0, gamma=2.0))
    uav = np.array([[100.0, 0.0, 0.0]])
    assert itf.power_dbm(uav) == pytest.approx([20.0 - 40.0])
    ch = Channel(ChannelConfig(interferer=InterfererConfig(x_m=0.0, y_m=0.0, p0_dbm=20.0,
                                                           gamma=2.0)),
                 1, np.random.SeedSequence(0))
    out = ch.apply(np.array([-20.0]), 0.0, uav, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1),
                   np.array([500.0, 0.0]))
    assert out == pytest.approx([-20.0 + 10 * math.log10(2.0)])


def test_receiver_offsets_quantisation_floor_and_dropouts():
    rec = Receiver(ReceiverConfig(offset_db=3.0, quantisation_db=1.0, sensitivity_dbm=-100.0,
                                  dropout_prob=0.1), 4, _gen(9))
    assert np.all(np.abs(rec.offset_db) <= 3.0) and np.ptp(rec.offset_db) > 0.5
    p = _gen(10).uniform(-110.0, -60.0, (5000, 4))
    reads = np.array([rec.read(row) for row in p])
    got = ~np.isnan(reads)
    assert np.all(reads[got] >= -100.0)                               # nothing below the floor
    assert np.all(reads[got] == np.round(reads[got]))                 # 1 dB steps
    err = reads - (p + rec.offset_db)
    assert np.all(np.abs(err[got]) <= 0.5 + 1e-9)                     # offset, then rounding
    above = (p + rec.offset_db) >= -99.5
    frac_lost = 1.0 - got[above].mean()
    assert frac_lost == pytest.approx(0.1, abs=0.015)
    assert not got[(p + rec.offset_db) < -100.5].any()


# -- the whole channel --------------------------------------------------------------------------
def _world_inputs(m: int, k: int):
    rng = _gen(11)
    return (rng.normal(-70, 5, m), float(k), rng.uniform(-500, 500, (m, 3)) + [0, 0, 600],
            rng.normal(0, 3, (m, 3)), rng.normal(0, 1, (m, 3)), rng.uniform(-3, 3, m),
            np.array([10.0, -20.0]))


def _everything() -> ChannelConfig:
    return ChannelConfig(shadowing=ShadowingConfig(), fading=FadingConfig(),
                         antenna=AntennaConfig(rear_loss_db=2.0), two_ray=TwoRayConfig(),
                         receiver=ReceiverConfig(offset_db=3.0, quantisation_db=0.5,
                                                 sensitivity_dbm=-90.0, dropout_prob=0.05),
                         interferer=InterfererConfig(x_m=300.0, y_m=0.0, p0_dbm=0.0))


def test_channel_is_deterministic_under_its_seed():
    def run(seed: int) -> np.ndarray:
        ch = Channel(_everything(), 6, np.random.SeedSequence(seed))
        return np.array([ch.apply(*_world_inputs(6, k)) for k in range(30)])

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert np.isnan(a).any() and (~np.isnan(a)).sum() > 100
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(c))


def test_one_component_on_leaves_the_others_draws_alone():
    base = ChannelConfig(shadowing=ShadowingConfig())
    more = ChannelConfig(shadowing=ShadowingConfig(), fading=FadingConfig())
    a = Channel(base, 3, np.random.SeedSequence(4)).shadowing.at(np.array([[5.0, 6.0]]))
    b = Channel(more, 3, np.random.SeedSequence(4)).shadowing.at(np.array([[5.0, 6.0]]))
    assert a == b


def _world_rss(tmp_path, name: str, scenario: Scenario, seed: int, steps: int = 400) -> list[str]:
    truth = tmp_path / f"{name}.csv"
    vs = [VehicleConfig(sysid=1, start_x_m=200.0, start_y_m=0.0),
          VehicleConfig(sysid=2, start_x_m=0.0, start_y_m=800.0),
          VehicleConfig(sysid=3, start_x_m=-300.0, start_y_m=-300.0)]
    cfg = SwarmConfig(vehicles=vs, scenario=scenario, seed=seed, base_port=0, truth_csv=truth,
                      rf=RfConfig(p0_dbm=25.0, gamma=2.2, sigma0_db=0.5))
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in vs]
    try:
        w = SwarmWorld(cfg, socks)
        for _ in range(steps):
            w.step()
        w.close()
    finally:
        for s in socks:
            s.close()
    rows = truth.read_text().splitlines()
    head = rows[0].split(",")
    cols = [head.index(f"uav{k}_rss_dbm") for k in (1, 2, 3)]
    return [",".join(r.split(",")[c] for c in cols) for r in rows[1:]]


def test_default_channel_gives_the_rss_stream_of_before(tmp_path):
    seg = [{"mode": "cv", "duration_s": 3600.0}]
    plain = _world_rss(tmp_path, "none", Scenario.from_dict({"segments": seg}), seed=7)
    # what sitl_sim drew before the channel existed: the log-distance model on the first child
    # of the seed, on the drones' true positions (on the ground here), one epoch a second
    model = LogDistanceRssModel(25.0, 2.2, 1.0, 0.5)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(7).spawn(2)[0]))
    pos = np.array([[200.0, 0.0, 0.0], [0.0, 800.0, 0.0], [-300.0, -300.0, 0.0]])
    ref = [",".join(f"{v:.3f}" for v in model.simulate(pos, np.zeros(2), rng))
           for _ in range(len(plain))]
    assert len(plain) == 40
    assert plain == ref
    for ch in ({}, {"preset": "off"}, {"shadowing": {"sigma_db": 0.0}}):
        sc = Scenario.from_dict({"segments": seg, "channel": ch})
        assert _world_rss(tmp_path, "off", sc, seed=7) == plain
    real = Scenario.from_dict({"segments": seg, "channel": {"preset": "realistic"}})
    rows = _world_rss(tmp_path, "real", real, seed=7)
    assert rows != plain
    vals = np.array([[float(x) for x in r.split(",")] for r in rows])
    assert np.all(vals == np.round(vals))                  # quantised to 1 dB


# -- configuration ------------------------------------------------------------------------------
def test_preset_and_overrides_merge_per_component():
    cfg = ChannelConfig.from_dict({"preset": "realistic", "shadowing": {"sigma_db": 8.0},
                                   "fading": {}})
    assert cfg.shadowing == ShadowingConfig(sigma_db=8.0, decorrelation_m=100.0)
    assert cfg.fading == FadingConfig()
    assert cfg.antenna == AntennaConfig(pattern="dipole", rear_loss_db=2.0)
    assert cfg.receiver == ReceiverConfig(offset_db=3.0, quantisation_db=1.0,
                                          sensitivity_dbm=-110.0)
    assert cfg.two_ray is None and cfg.interferer is None
    assert ChannelConfig.from_dict(cfg.to_dict()) == cfg
    assert not ChannelConfig.from_dict({}).enabled
    assert PRESETS["realistic"]["shadowing"] == {"sigma_db": 6.0, "decorrelation_m": 100.0}


@pytest.mark.parametrize("bad, where", [
    ({"shadowing": {"sigma": 3}}, "scenario.channel.shadowing.sigma: unknown key"),
    ({"preset": "urban"}, "scenario.channel.preset"),
    ({"antenna": {"pattern": "yagi"}}, "scenario.channel.antenna.pattern"),
    ({"receiver": {"dropout_prob": 2}}, "scenario.channel.receiver.dropout_prob"),
    ({"interferer": {"x_m": 1}}, "scenario.channel.interferer.y_m: missing"),
    ({"fadeing": {}}, "scenario.channel.fadeing: unknown key"),
])
def test_bad_channel_keys_name_their_path(bad, where):
    with pytest.raises(SitlConfigError, match=where.replace(".", r"\.")):
        Scenario.from_dict({"segments": [{"mode": "cv", "duration_s": 1.0}], "channel": bad})


def test_the_mission_model_hands_sitl_sim_what_the_file_says():
    full = {"carrier_hz": 915e6, "shadowing": {"sigma_db": 4.0}, "fading": {},
            "antenna": {"pattern": "patch", "boresight": "down"}, "two_ray": {},
            "receiver": {"dropout_prob": 0.1}, "interferer": {"x_m": 1.0, "y_m": 2.0}}
    m = MissionChannel.model_validate(full)
    # what gcs-loc sim hands over (the mission's scenario dumped without defaults)
    assert ChannelConfig.from_dict(m.model_dump(exclude_defaults=True)) == ChannelConfig.from_dict(
        full)
    sc = MissionScenario.model_validate({"segments": [{"mode": "cv", "duration_s": 5}],
                                         "channel": {"preset": "realistic",
                                                     "receiver": {"dropout_prob": 0.2}}})
    got = Scenario.from_dict(sc.model_dump(exclude_defaults=True)).channel
    assert got.receiver == ReceiverConfig(offset_db=3.0, quantisation_db=1.0,
                                          sensitivity_dbm=-110.0, dropout_prob=0.2)
    assert got.shadowing == ShadowingConfig()
    # an override equal to a default still overrides the preset
    sc = MissionScenario.model_validate({"segments": [{"mode": "cv", "duration_s": 5}],
                                         "channel": {"preset": "realistic",
                                                     "receiver": {"offset_db": 0.0},
                                                     "shadowing": {"sigma_db": 0.0}}})
    got = Scenario.from_dict(sc.model_dump(exclude_defaults=True)).channel
    assert got.receiver.offset_db == 0.0 and got.shadowing.sigma_db == 0.0
    # the full dump (every key, None where not given) reads the same as the file
    for m in (MissionChannel.model_validate(full),
              MissionChannel.model_validate({"preset": "realistic", "fading": {"k_factor": 2}})):
        assert ChannelConfig.from_dict(m.model_dump()) == ChannelConfig.from_dict(
            m.model_dump(exclude_defaults=True))
    # no channel at all: nothing reaches sitl_sim
    plain = MissionScenario.model_validate({"segments": [{"mode": "cv", "duration_s": 5}]})
    assert "channel" not in plain.model_dump(exclude_defaults=True)


def test_mission_validation_names_the_bad_channel_key():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="channel.shadowing.sigma_db"):
        MissionScenario.model_validate({"segments": [{"mode": "cv", "duration_s": 5}],
                                        "channel": {"shadowing": {"sigma_db": -1}}})


def test_sitl_sim_reads_the_channel_of_a_mission_file():
    from sitl_sim.cli import build_parser, config_from_args

    root = Path(__file__).resolve().parents[2]
    a = build_parser().parse_args(["--mission", str(root / "missions" / "paper-realistic.yaml")])
    ch = config_from_args(a).scenario.channel
    assert ch == ChannelConfig.from_dict({"preset": "realistic"})
    a = build_parser().parse_args(["--mission", str(root / "missions" / "paper.yaml")])
    assert not config_from_args(a).scenario.channel.enabled


def test_shadowing_float32_cosines_stay_within_a_hundredth_of_a_db():
    f = ShadowingField(ShadowingConfig(6.0, 100.0), _gen(12))
    xy = _gen(13).uniform(-20_000, 20_000, (5000, 2))
    exact = f.amp_db * np.cos(xy @ f.k_rad_per_m + f.phase_rad).sum(axis=-1)
    assert np.max(np.abs(f.at(xy) - exact)) < 0.01
