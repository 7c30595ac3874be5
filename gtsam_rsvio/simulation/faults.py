"""Faults for the robustness benchmark, injected into a simulated sequence (issue 13).

Syntax (``gtsam-rsvio simulate ... --fault NAME=VALUE``, repeatable; times in seconds since the
first IMU sample, the IMU clock of the truth spline):

| fault | VALUE | what is written |
|---|---|---|
| ``imu_gap`` | ``T:D`` | IMU rows with ``T <= t < T + D`` removed (``imu0/data.csv``) |
| ``no_features`` | ``T:D`` | frames whose row 0 is exposed in ``[T, T + D)`` keep their stamps; feature mode: no observations; images mode: uniform grey 128 (textureless) |
| ``black_images`` | ``T:D`` | the same frames: images mode all black (0); feature mode: no observations |
| ``imu_spike`` | ``T:V[:AXIS]`` | the IMU sample nearest T has axis AXIS (``gx gy gz`` rad/s, ``ax ay az`` m/s^2; default ``gx``) set to V |
| ``rest`` | ``T:D[:RAMP]`` | the body holds still over ``[T, T + D]``; it slows down over the RAMP s before (default 1.0) and speeds up over the RAMP s after |

Feature mode, after a visual outage: a track alive before it cannot be followed through it, so
its later observations get a new id (the landmark is listed again under the new id in
``truth/landmarks.csv``; outlier flags follow).

``rest`` is a time warp of the profile's analytic design (``profiles.design_pose``): the control
points of the truth spline hold ``design(tau(t))`` with ``tau' = 1 - b(t)``, ``b`` a bump that rises
from 0 to 1 over ``[T - RAMP, T]`` with the quintic smoothstep ``S(x) = x^3 (10 - 15 x + 6 x^2)``,
stays 1 on ``[T, T + D]`` and falls back over ``[T + D, T + D + RAMP]``. ``tau`` is C3 (``S'``,
``S''`` vanish at both ends), so the spline stays C2; on the hold every control point is the same
pose, so ``omega_B = 0`` and ``acc_W = 0`` exactly and the IMU reads gravity + bias + noise. After
the rest the design resumes ``D + RAMP`` s later in design time than without it. The camera keeps
rendering / tracking through the rest. The ground truth written (``state_groundtruth_estimate0``,
``truth/spline.npz``) is the warped trajectory; sensor faults leave the truth unchanged (the ground
truth keeps every IMU stamp, also those of a gap).

Every fault applied is recorded in ``truth.yaml`` under ``faults`` (a list, in the order given):
``name``, ``t_start_s``, ``duration_s``, ``t_start_ns`` / ``t_end_ns`` (absolute, the faulted
interval), and per kind ``imu_samples_removed`` and the last / first kept stamps around the gap
(``gap_t_start_ns``, ``gap_t_end_ns``), ``frames`` and ``frame_t_ns`` (the affected camera stamps),
``sample_t_ns`` / ``axis`` / ``value`` / ``original_value`` (spike), ``ramp_s`` / ``hold_p_W_B``
(rest).

Example::

    from gtsam_rsvio.simulation import SimConfig, write_sequence
    from gtsam_rsvio.simulation.faults import parse_faults, simulate_with_faults
    r = simulate_with_faults(SimConfig(profile="medium-1", duration_s=20), parse_faults(["imu_gap=8:0.5"]))
    write_sequence(r, "out/medium-1-gap")
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from gtsam_rsvio.datasets.sequence import FrameObservations, ImuSamples
from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.features import FrameTruth
from gtsam_rsvio.simulation.simulate import SimResult, simulate, truth_dict
from gtsam_rsvio.timeutil import NS_PER_S, to_rel_s

INTERVAL_FAULTS = ("imu_gap", "no_features", "black_images", "rest")
FAULTS = INTERVAL_FAULTS + ("imu_spike",)
AXES = ("gx", "gy", "gz", "ax", "ay", "az")
DEFAULT_RAMP_S = 1.0
GREY_TEXTURELESS = 128


@dataclass(frozen=True)
class Fault:
    """One fault: ``name`` of :data:`FAULTS`, start ``t_start_s`` (IMU clock, s since the first IMU
    sample), ``duration_s`` (interval faults), ``value`` (imu_spike: the value; rest: the ramp, s),
    ``axis`` (imu_spike)."""

    name: str
    t_start_s: float
    duration_s: float = 0.0
    value: float = 0.0
    axis: str = ""

    def spec(self) -> str:
        """The ``NAME=VALUE`` text that parses back to this fault."""
        if self.name == "imu_spike":
            return f"imu_spike={self.t_start_s:g}:{self.value:g}:{self.axis}"
        tail = f":{self.value:g}" if self.name == "rest" else ""
        return f"{self.name}={self.t_start_s:g}:{self.duration_s:g}{tail}"


def parse_fault(item: str) -> Fault:
    """``"imu_gap=8.0:0.5"`` -> :class:`Fault` (the module docstring's table); bad text raises ConfigError."""
    if "=" not in item:
        raise ConfigError(f"--fault expects NAME=VALUE, got {item!r}")
    name, value = (s.strip() for s in item.split("=", 1))
    if name not in FAULTS:
        raise ConfigError(f"--fault {item!r}: unknown fault {name!r} (faults: {', '.join(FAULTS)})")
    parts = [s.strip() for s in value.split(":")]
    try:
        if name == "imu_spike":
            if len(parts) not in (2, 3):
                raise ValueError
            axis = parts[2] if len(parts) == 3 else "gx"
            if axis not in AXES:
                raise ConfigError(f"--fault {item!r}: axis {axis!r} is not one of {', '.join(AXES)}")
            f = Fault(name, float(parts[0]), 0.0, float(parts[1]), axis)
        else:
            if len(parts) not in ((2, 3) if name == "rest" else (2,)):
                raise ValueError
            ramp = float(parts[2]) if len(parts) == 3 else (DEFAULT_RAMP_S if name == "rest" else 0.0)
            f = Fault(name, float(parts[0]), float(parts[1]), ramp)
    except ValueError:
        form = {"imu_spike": "T:VALUE[:AXIS]", "rest": "T:DURATION[:RAMP]"}.get(name, "T:DURATION")
        raise ConfigError(f"--fault {item!r}: expected {name}={form} (seconds)") from None
    vals = (f.t_start_s, f.duration_s, f.value)
    if not all(np.isfinite(vals)) or f.t_start_s < 0:
        raise ConfigError(f"--fault {item!r}: times must be finite and T >= 0")
    if name in INTERVAL_FAULTS and not f.duration_s > 0:
        raise ConfigError(f"--fault {item!r}: the duration must be positive")
    if name == "rest" and not f.value > 0:
        raise ConfigError(f"--fault {item!r}: the ramp must be positive")
    return f


def parse_faults(items) -> tuple[Fault, ...]:
    return tuple(parse_fault(i) for i in items or ())


# --------------------------------------------------------------------------------------- rest

def _smooth_integral(x: np.ndarray) -> np.ndarray:
    """int_0^x S(u) du for the quintic smoothstep S (x clipped to [0, 1]): x^4 (5/2 - 3 x + x^2)."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 4 * (2.5 - 3.0 * x + x * x)


def rest_time_warp(rests):
    """``tau(t)`` of the module docstring for the ``rest`` faults ``rests`` (non-overlapping,
    ramps included); None when there is none."""
    rests = sorted(rests, key=lambda f: f.t_start_s)
    if not rests:
        return None
    for a, b in zip(rests[:-1], rests[1:]):
        if a.t_start_s + a.duration_s + a.value > b.t_start_s - b.value:
            raise ConfigError(f"rest faults {a.spec()} and {b.spec()} overlap (ramps included)")

    def tau(t):
        t = np.asarray(t, dtype=np.float64)
        out = t.copy()
        for f in rests:
            T, D, r = f.t_start_s, f.duration_s, f.value
            # time "lost" to this rest up to t: int of the bump b = r I(x_in) + (t - T in hold) + r (x_out - I(x_out))
            x_in = (t - (T - r)) / r
            hold = np.clip(t - T, 0.0, D)
            x_out = np.clip((t - T - D) / r, 0.0, 1.0)
            out -= r * _smooth_integral(x_in) + hold + r * (x_out - _smooth_integral(x_out))
        return out

    return tau


# ---------------------------------------------------------------------------------- injection

@dataclass
class FaultedSimResult(SimResult):
    """A :class:`SimResult` whose images are replaced over the visual-fault intervals (images mode):
    ``image_faults`` holds ``(t_start_s, t_end_s, grey)`` triples, grey 0 = black, 128 = textureless."""

    image_faults: tuple = field(default_factory=tuple)

    def render(self, k: int, room=None, bearings=None) -> np.ndarray:
        t = self.frame_time_imu_s(k)
        for a, b, grey in self.image_faults:
            if a <= t < b:
                cam = self.camera_true
                return np.full((int(cam.height), int(cam.width)), grey, dtype=np.uint8)
        return super().render(k, room, bearings)


def _frames_in(r: SimResult, a_s: float, b_s: float) -> list[int]:
    return [k for k in range(len(r.frame_t_cam_ns)) if a_s <= r.frame_time_imu_s(k) < b_s]


def _blank_features(r: SimResult, frames: list[int]) -> None:
    """Feature mode: no observations in ``frames``; tracks alive before get new ids after."""
    seq = r.sequence
    feats = list(seq.features)
    k0, k1 = frames[0], frames[-1]
    for k in frames:
        f = feats[k]
        feats[k] = FrameObservations(f.t_ns, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
        if k < len(r.frame_truth):
            r.frame_truth[k] = FrameTruth(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool))
    before = set()
    for f in feats[:k0]:
        before.update(int(i) for i in f.feature_ids)
    offset = max(r.landmarks_W, default=-1) + 1
    for k in range(k1 + 1, len(feats)):
        f = feats[k]
        if not len(f):
            continue
        old = np.isin(f.feature_ids, list(before))
        if not old.any():
            continue
        ids = np.where(old, f.feature_ids + offset, f.feature_ids)
        o = np.argsort(ids, kind="stable")                  # ids increase within a frame (the file format)
        feats[k] = FrameObservations(f.t_ns, ids[o], f.uv_raw[o], f.xy_norm[o])
        if k < len(r.frame_truth):
            ft = r.frame_truth[k]
            r.frame_truth[k] = FrameTruth(ids[o], ft.uv_true[o], ft.t_row_s[o], ft.outlier[o])
        for i in f.feature_ids[old]:
            i = int(i)
            if i + offset not in r.landmarks_W:
                r.landmarks_W[i + offset] = r.landmarks_W[i]
                if i in r.outlier_ids:
                    r.outlier_ids.add(i + offset)
    seq.features = feats


def _interval_record(f: Fault, t0_ns: int) -> dict:
    a = int(t0_ns + round(f.t_start_s * NS_PER_S))
    return {"name": f.name, "spec": f.spec(), "t_start_s": float(f.t_start_s), "duration_s": float(f.duration_s),
            "t_start_ns": a, "t_end_ns": int(t0_ns + round((f.t_start_s + f.duration_s) * NS_PER_S))}


def simulate_with_faults(cfg: SimConfig, faults, progress: bool = False, observations: bool = True) -> SimResult:
    """:func:`~gtsam_rsvio.simulation.simulate` with ``faults`` (:class:`Fault` or ``NAME=VALUE``
    strings) applied; ``result.truth["faults"]`` records them (module docstring)."""
    faults = tuple(parse_fault(f) if isinstance(f, str) else f for f in faults)
    cfg = cfg.validate()
    for f in faults:
        if f.t_start_s >= cfg.duration_s:
            raise ConfigError(f"fault {f.spec()} starts after the sequence ({cfg.duration_s:g} s)")
    r = simulate(cfg, progress=progress, observations=observations,
                 time_warp=rest_time_warp([f for f in faults if f.name == "rest"]))
    seq, t0 = r.sequence, r.t0_ns
    records, image_faults = [], []
    for f in faults:
        rec = _interval_record(f, t0) if f.name in INTERVAL_FAULTS else {"name": f.name, "spec": f.spec(),
                                                                         "t_start_s": float(f.t_start_s)}
        if f.name == "imu_gap":
            imu = seq.imu
            t = to_rel_s(imu.t_ns, t0)
            gap = (t >= f.t_start_s) & (t < f.t_start_s + f.duration_s)
            if not gap.any():
                raise ConfigError(f"fault {f.spec()} removes no IMU sample")
            i0, i1 = int(np.argmax(gap)), int(len(gap) - 1 - np.argmax(gap[::-1]))
            rec["imu_samples_removed"] = int(gap.sum())
            rec["gap_t_start_ns"] = int(imu.t_ns[i0 - 1]) if i0 > 0 else None
            rec["gap_t_end_ns"] = int(imu.t_ns[i1 + 1]) if i1 + 1 < len(imu) else None
            seq.imu = ImuSamples(imu.t_ns[~gap], imu.gyro_rad_s[~gap], imu.acc_m_s2[~gap])
        elif f.name == "imu_spike":
            imu = seq.imu
            i = int(np.argmin(np.abs(to_rel_s(imu.t_ns, t0) - f.t_start_s)))
            j = AXES.index(f.axis)
            g, a = imu.gyro_rad_s.copy(), imu.acc_m_s2.copy()
            arr = g if j < 3 else a
            rec.update({"sample_t_ns": int(imu.t_ns[i]), "axis": f.axis, "value": float(f.value),
                        "original_value": float(arr[i, j % 3])})
            arr[i, j % 3] = f.value
            seq.imu = ImuSamples(imu.t_ns, g, a)
        elif f.name in ("no_features", "black_images"):
            frames = _frames_in(r, f.t_start_s, f.t_start_s + f.duration_s)
            rec["frames"] = len(frames)
            rec["frame_t_ns"] = [int(r.frame_t_cam_ns[k]) for k in frames]
            if frames and cfg.mode == "features" and seq.features is not None:
                _blank_features(r, frames)
            elif cfg.mode == "images":
                image_faults.append((f.t_start_s, f.t_start_s + f.duration_s,
                                     0 if f.name == "black_images" else GREY_TEXTURELESS))
        elif f.name == "rest":
            mid = f.t_start_s + f.duration_s / 2
            rec.update({"ramp_s": float(f.value),
                        "hold_p_W_B": [float(x) for x in r.spline.evaluate(np.array([mid])).p_W_B[0]]})
        records.append(rec)
    if image_faults:
        base = {fl.name: getattr(r, fl.name) for fl in dataclasses.fields(SimResult)}
        r = FaultedSimResult(**base, image_faults=tuple(image_faults))
    r.truth = truth_dict(r)
    r.truth["faults"] = records
    seq.extras["truth"] = r.truth
    return r


__all__ = ["Fault", "FAULTS", "AXES", "parse_fault", "parse_faults", "rest_time_warp", "simulate_with_faults",
           "FaultedSimResult"]
