"""IMU data quality (gtsam_rsvio.datasets.imu_quality): sample faults, gaps, noise from the data.

Reference values: the simulator's noise is known exactly (``ImuConfig`` defaults, the EuRoC
ADIS16448 datasheet: gyro 1.6968e-4 rad/s/sqrt(Hz), accel 2.0e-3 m/s^2/sqrt(Hz)); the real data
are EuRoC V1_01 (``../shared/data/euroc-v1-01-sensors``, 145.6 s) and its 30 s excerpt in the gtsam
wheel, whose MAV rests on the ground 0-4.5 s (rotors off for the first 0.25 s, then spinning).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import SHARED

from gtsam_rsvio.datasets.imu_quality import (
    ImuQualityConfig,
    check_noise,
    clean_imu,
    find_gaps,
    hf_noise,
    nominal_period_ns,
    static_noise,
)
from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.sensors import ImuNoise

GYRO_C, ACC_C = 1.6968e-4, 2.0e-3          # simulator defaults = EuRoC datasheet
DATASHEET = ImuNoise(GYRO_C, 1.9393e-5, ACC_C, 3.0e-3, 200.0)
EUROC_IMU = SHARED / "data" / "euroc-v1-01-sensors" / "mav0" / "imu0" / "data.csv"


@functools.lru_cache(maxsize=None)
def _sim(profile: str, duration_s: float = 20.0) -> ImuSamples:
    from gtsam_rsvio.simulation import SimConfig, simulate

    return simulate(SimConfig(profile=profile, duration_s=duration_s), observations=False).sequence.imu


@functools.lru_cache(maxsize=None)
def _euroc() -> ImuSamples:
    if not EUROC_IMU.is_file():
        pytest.skip(f"real EuRoC data missing: {EUROC_IMU}")
    from gtsam_rsvio.datasets.common import read_imu

    return read_imu(EUROC_IMU)


def _eqvio() -> ImuSamples:
    from gtsam_rsvio.datasets.eqvio import default_eqvio_path, load_eqvio

    try:
        path = default_eqvio_path()
    except Exception as err:  # noqa: BLE001 - the wheel without its example data
        pytest.skip(f"gtsam example file missing: {err}")
    return load_eqvio(path, groundtruth=False).imu


def _with(imu: ImuSamples, i: int, gyro=None, acc=None, t_ns=None) -> ImuSamples:
    g, a, t = imu.gyro_rad_s.copy(), imu.acc_m_s2.copy(), imu.t_ns.copy()
    if gyro is not None:
        g[i] = gyro
    if acc is not None:
        a[i] = acc
    if t_ns is not None:
        t[i] = t_ns
    return ImuSamples(t, g, a)


# ------------------------------------------------------------------------------ sample faults

@pytest.mark.parametrize("name", ["fast-1", "fast-2", "medium-1", "slow-1", "euroc", "eqvio"])
def test_no_false_rejection_on_clean_data(name):
    imu = {"euroc": _euroc, "eqvio": _eqvio}.get(name, lambda: _sim(name))()
    kept, rep = clean_imu(imu)
    assert rep.n_rejected == 0 and len(kept) == len(imu), rep.counts
    # measured margin: the largest statistic is 2.5-3.0 (simulator) and 4.3 (EuRoC) for a threshold of 25
    assert rep.max_spike_z < ImuQualityConfig().spike_threshold_sigma / 4


def test_one_sample_at_1000_rad_s_is_rejected():
    imu = _sim("fast-1")
    i = 2345                                            # mid-motion (t = 11.7 s)
    bad = _with(imu, i, gyro=[1000.0, imu.gyro_rad_s[i, 1], imu.gyro_rad_s[i, 2]])
    kept, rep = clean_imu(bad)
    assert rep.n_rejected == 1 and rep.counts["out_of_range"] == 1
    assert rep.rejected_t_ns.tolist() == [int(imu.t_ns[i])] and rep.rejected_reason == ("out_of_range",)
    np.testing.assert_array_equal(kept.t_ns, np.delete(imu.t_ns, i))
    # with a range that admits it, the same sample is a spike
    _, rep2 = clean_imu(bad, ImuQualityConfig(gyro_range_rad_s=5000.0))
    assert rep2.counts["spike"] == 1 and rep2.n_rejected == 1


@pytest.mark.parametrize("profile, i, axis, value", [
    ("medium-1", 100, 2, 0.5),       # at rest: 0.5 rad/s on one gyro axis (200 sigma)
    ("fast-1", 3000, 0, None),       # peak of fast motion: +15 rad/s on top of the signal
])
def test_in_range_spike_is_rejected(profile, i, axis, value):
    imu = _sim(profile)
    g = imu.gyro_rad_s[i].copy()
    g[axis] = value if value is not None else g[axis] + 15.0
    kept, rep = clean_imu(_with(imu, i, gyro=g))
    assert rep.counts["spike"] == 1 and rep.n_rejected == 1 and rep.rejected_t_ns[0] == imu.t_ns[i]


def test_accel_spike_and_burst_of_three():
    imu = _sim("medium-1")
    a = imu.acc_m_s2.copy()
    a[5000 // 2:5000 // 2 + 3, 1] += 60.0              # 3 consecutive samples (a 15 ms glitch)
    _, rep = clean_imu(ImuSamples(imu.t_ns, imu.gyro_rad_s, a))
    assert rep.counts["spike"] == 3 and rep.n_rejected == 3


def test_non_finite_and_time_faults_counted_by_reason():
    imu = _sim("medium-1")
    bad = _with(imu, 10, acc=[np.nan, 0.0, 9.81])
    bad = _with(bad, 20, gyro=[np.inf, 0.0, 0.0])
    bad = _with(bad, 30, t_ns=int(imu.t_ns[29]))          # repeats the previous stamp
    bad = _with(bad, 40, acc=[0.0, 0.0, 200.0])           # beyond 16 g
    kept, rep = clean_imu(bad)
    assert rep.counts == {"non_finite": 2, "time_not_increasing": 1, "out_of_range": 1, "spike": 0}
    assert np.all(np.diff(kept.t_ns) > 0) and np.all(np.isfinite(kept.gyro_rad_s))
    assert "4 of 4000" in rep.summary()


def test_config_rejects_bad_values():
    with pytest.raises(ConfigError, match="gap_factor"):
        ImuQualityConfig(gap_factor=1.0)
    with pytest.raises(ConfigError, match="noise_policy"):
        ImuQualityConfig(noise_policy="sometimes")


# ------------------------------------------------------------------------------------- gaps

def test_gaps_listed_exactly():
    imu = _sim("medium-1")
    t = imu.t_ns
    drop = np.zeros(len(t), bool)
    drop[1600:1607] = True          # 35 ms (7 samples)
    drop[3000] = True               # one sample: an interval of 2x, not a gap at factor 2.5
    keep = ~drop
    g = find_gaps(ImuSamples(t[keep], imu.gyro_rad_s[keep], imu.acc_m_s2[keep]))
    assert g == [(int(t[1599]), int(t[1607]))]
    assert nominal_period_ns(imu) == 5_000_000
    assert len(find_gaps(ImuSamples(t[keep], imu.gyro_rad_s[keep], imu.acc_m_s2[keep]), gap_factor=1.5)) == 2
    assert find_gaps(_euroc()) == []


# ------------------------------------------------------------------------------------ noise

@pytest.mark.parametrize("profile", ["fast-1", "medium-1", "slow-1", "fast-2"])
def test_static_noise_on_simulator_matches_truth(profile):
    st = static_noise(_sim(profile))
    assert st is not None and st.stretches[0][0] == _sim(profile).t_ns[0]       # the 1 s rest at the start
    # measured: gyro +1..+3 %, accel -4..+2 % (one 1 s window, 200 samples x 3 axes)
    assert st.gyroscope_noise_density == pytest.approx(GYRO_C, rel=0.08)
    assert st.accelerometer_noise_density == pytest.approx(ACC_C, rel=0.08)


@pytest.mark.parametrize("profile, acc_rel", [("fast-1", 0.6), ("fast-2", 0.6), ("medium-1", 0.05), ("slow-1", 0.05)])
def test_high_frequency_noise_bias_on_simulator(profile, acc_rel):
    """Gyro within 2 % on every profile; accel within 3 % on medium/slow and +50 % on fast (the
    truth spline's jerk jumps every 2 samples; noise-free fast-1 alone reads 0.9 sigma_d)."""
    hf = hf_noise(_sim(profile))
    assert hf.gyroscope_noise_density == pytest.approx(GYRO_C, rel=0.03)
    ratio = hf.accelerometer_noise_density / ACC_C
    assert 0.95 < ratio < 1 + acc_rel
    if acc_rel > 0.1:
        assert ratio > 1.3                  # the documented fast bias, so the bound is not vacuous


def test_check_noise_flags_a_wrong_model_and_uses_the_measured():
    imu = _sim("medium-1")
    wrong = ImuNoise(GYRO_C / 4, 1.9393e-5, ACC_C * 250, 3e-3, 200.0)   # the real case
    chk = check_noise(imu, wrong)
    assert chk.measured.method == "static"
    assert chk.gyro_disagrees and chk.acc_disagrees and chk.disagrees
    assert chk.gyro_ratio == pytest.approx(4.0, rel=0.1) and chk.acc_ratio == pytest.approx(1 / 250, rel=0.1)
    assert chk.use.gyroscope_noise_density == pytest.approx(GYRO_C, rel=0.08)
    assert chk.use.accelerometer_noise_density == pytest.approx(ACC_C, rel=0.08)
    assert chk.use.gyroscope_random_walk == wrong.gyroscope_random_walk and chk.use.rate_hz == 200.0
    assert "disagrees beyond 3x on the gyroscope and the accelerometer" in chk.message
    ok = check_noise(imu, DATASHEET)
    assert not ok.disagrees
    assert check_noise(imu, wrong, ImuQualityConfig(noise_policy="given")).use == wrong
    b = check_noise(imu, wrong, ImuQualityConfig(noise_policy="bounded")).use
    assert b.gyroscope_noise_density == pytest.approx(GYRO_C, rel=0.08)            # raised to the measured
    assert b.accelerometer_noise_density == pytest.approx(3 * ACC_C, rel=0.08)     # cut to 3x the measured


def test_check_noise_without_rest_uses_high_frequency():
    imu = _sim("medium-1")
    moving = imu.between(int(imu.t_ns[0]) + 3_000_000_000, int(imu.t_ns[-1]) + 1)
    chk = check_noise(moving, DATASHEET)
    assert chk.static is None and chk.measured.method == "high-frequency" and not chk.disagrees
    assert chk.gyro_ratio == pytest.approx(1.0, abs=0.03) and chk.acc_ratio == pytest.approx(1.0, abs=0.03)


def test_euroc_static_start():
    """Real EuRoC V1_01: rotors off (0-0.25 s) the datasheet holds (gyro 0.81x, accel 0.97x); on the
    ground with rotors spinning (still stretch 1.3-3.9 s) 3.7x / 4.9x; in flight the high-frequency
    residual reads 16-23x / 36-55x (rotor vibration)."""
    imu = _euroc()
    t0 = int(imu.t_ns[0])
    quiet = static_noise(imu.between(t0, t0 + 300_000_000), ImuQualityConfig(static_window_s=0.2, static_step_s=0.05))
    assert 0.6 < quiet.gyroscope_noise_density / GYRO_C < 1.0
    assert 0.8 < quiet.accelerometer_noise_density / ACC_C < 1.2
    start = imu.between(t0, t0 + 6_000_000_000)
    chk = check_noise(start, DATASHEET)
    assert chk.measured.method == "static"
    a, b = chk.measured.stretches[0]
    assert 1.0 < (a - t0) / 1e9 < 1.6 and 3.5 < (b - t0) / 1e9 < 4.5
    assert 3.0 < chk.gyro_ratio < 4.5 and 4.0 < chk.acc_ratio < 6.0 and chk.disagrees
    hf = hf_noise(imu.between(t0 + 20_000_000_000, t0 + 40_000_000_000))
    assert hf.gyroscope_noise_density / GYRO_C > 10 and hf.accelerometer_noise_density / ACC_C > 25


def test_noise_free_data_keep_the_given_level():
    """A simulator's exact IMU measures 5e-6x the datasheet gyro noise; used as the model it
    made the IMU factors outweigh the visual ones 1e10x and every window's marginalization
    failed. A sensor measured below 1e-3 x its given density keeps the given one (and says so);
    the issue's misstated file (gyro 4x low, accel 250x high) still gets the measured levels
    (the test above)."""
    import dataclasses

    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    cfg = SimConfig(profile="medium-1", duration_s=6.0, seed=0)
    imu = simulate(dataclasses.replace(cfg, imu=dataclasses.replace(cfg.imu, noise=False)), observations=False).sequence.imu
    chk = check_noise(imu, DATASHEET)
    assert chk.gyro_ratio < 1e-3 and chk.acc_ratio < 1e-3
    assert chk.use.gyroscope_noise_density == DATASHEET.gyroscope_noise_density
    assert chk.use.accelerometer_noise_density == DATASHEET.accelerometer_noise_density
    assert "gyroscope and accelerometer measured below 0.001 x given" in chk.message
