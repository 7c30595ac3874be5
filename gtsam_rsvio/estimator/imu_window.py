"""The window's IMU factors: which samples go on which bias, under which tag.

The raw IMU factors (eq. 10) of the interval ``[t_a, t_b)`` between two window frames sit on
the older frame's bias ``b_a`` (tag ``("imu", fid_a)``), with the bias random walk
``b_a -> b_b`` (eq. 11, tag ``("bias", fid_a)``). Two more groups hold the control points a
frame's rows reach beyond the frames themselves:

- the *head*, from the spline's start to the first frame, on the first frame's bias (tag
  ``("imu_head",)``): rows before the first timestamp (a negative offset or line delay within
  their ranges) need control points that only these samples constrain; without them a -4 ms
  offset left the first control point free and the first keyframe 5 m off (medium-1). They are
  marginalized with the first keyframe;
- the *tail*, from the newest frame to the spline's end, on the newest bias (tag
  ``("imu_tail",)``), replaced at every frame: the newest rows reach past its timestamp (up to
  ``H * td``), and the IMU prediction of the next frame must start from a constrained state.

When the oldest keyframe leaves with strategy 1 (``ctrl-vio``), its raw interval becomes one
preintegration factor (eq. 12) on its bias, but for the samples that reach the control points the
window keeps: :meth:`WindowImu.preintegrate_leaving`.
"""

from __future__ import annotations

import numpy as np

from gtsam_rsvio import factors as fx
from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.estimator.frames import WindowFrame
from gtsam_rsvio.keys import bias_key


class WindowImu:
    """The IMU stream on the window's clock (seconds since ``t0_ns``) and the factors made of it.

    ``max_bridge_s``: the longest gap between samples inside an interval the spline bridges
    (longer gaps end the segment before an interval is made: :mod:`.segments`).
    """

    def __init__(self, t_s: np.ndarray, gyro_rad_s: np.ndarray, acc_m_s2: np.ndarray, noise,
                 gravity_m_s2: float, max_bridge_s: float):
        self.t_s = t_s
        self.gyro_rad_s = gyro_rad_s
        self.acc_m_s2 = acc_m_s2
        self.noise = noise
        self.gravity_m_s2 = float(gravity_m_s2)
        self.max_bridge_s = float(max_bridge_s)

    def between(self, t_a: float, t_b: float):
        """Samples with ``t_a <= t < t_b``: (t_s, gyro, acc)."""
        a, b = np.searchsorted(self.t_s, [t_a, t_b], side="left")
        return self.t_s[a:b], self.gyro_rad_s[a:b], self.acc_m_s2[a:b]

    def add_interval(self, window, layout, a: WindowFrame, b: WindowFrame) -> None:
        """Raw IMU factors of ``[t_a, t_b)`` on ``b_a`` and the walk ``b_a -> b_b``."""
        t, w, acc = self.between(a.t_s, b.t_s)
        gap = np.diff(np.concatenate([[a.t_s], t, [b.t_s]])).max()
        if gap > self.max_bridge_s:  # breaks are caught before; this guards the invariant
            raise EstimationError(f"IMU gap of {gap * 1e3:.1f} ms between frames {a.t_ns} and {b.t_ns} ns")
        if len(t):  # none: the interval lies in a bridged gap, the spline holds it (segments.py)
            window.add_all(self._raw(layout, t, w, acc, a.t_s, a.fid), ("imu", a.fid))
        window.add(fx.bias_random_walk_factor(bias_key(a.fid), bias_key(b.fid), b.t_s - a.t_s, self.noise),
                   ("bias", a.fid))

    def add_head(self, window, layout, first: WindowFrame, t_spline_start_s: float) -> None:
        """Samples from the spline's start to the first frame, on the first frame's bias."""
        t, w, acc = self.between(t_spline_start_s, first.t_s)
        if len(t):
            window.add_all(self._raw(layout, t, w, acc, float(t[0]), first.fid), ("imu_head",))

    def add_tail(self, window, layout, newest: WindowFrame, t_spline_end_s: float) -> None:
        """The tail group: samples from the newest frame to the spline's end."""
        t, w, acc = self.between(newest.t_s, t_spline_end_s - 1e-9)
        if len(t):
            window.add_all(self._raw(layout, t, w, acc, newest.t_s, newest.fid), ("imu_tail",))

    def new_frame(self, window, layout, prev: WindowFrame, new: WindowFrame, t_spline_end_s: float) -> None:
        """A frame joins: the tail group goes, the interval ``prev -> new`` comes, and the tail
        group anew from ``new`` (in this order: the window's factor order stays as it was)."""
        window.remove_tag(("imu_tail",))
        self.add_interval(window, layout, prev, new)
        self.add_tail(window, layout, new, t_spline_end_s)

    def join_intervals(self, window, layout, a: WindowFrame, b: WindowFrame, c: WindowFrame) -> None:
        """Frame ``b`` leaves (not a keyframe): the intervals ``a -> b -> c`` become one ``a -> c``
        on ``b_a`` (sec. III-E); the caller erases ``b``'s bias key."""
        for tag in (("imu", a.fid), ("imu", b.fid), ("bias", a.fid), ("bias", b.fid)):
            window.remove_tag(tag)
        self.add_interval(window, layout, a, c)

    def preintegrate_leaving(self, window, layout, s: WindowFrame, s1: WindowFrame, b_s, first_kept_cp: int) -> None:
        """Strategy 1: the raw interval ``[t_s, t_s1)`` of the leaving keyframe ``s`` becomes one
        preintegration factor (eq. 12) on ``b_s``, up to ``t_cut``, the first time whose four
        control points reach ``first_kept_cp`` (the first one the window keeps):

            t_cut = t_origin + (first_kept_cp - 3) dt   (segment i holds control points i..i+3)

        Samples from ``t_cut`` on stay raw factors on ``b_s`` and are marginalized as they are:
        they are what ties the kept control points ``first_kept_cp ..`` to the leaving ones. A
        preintegration factor over the whole interval reads the spline only at ``t_s`` and
        ``t_s1``, and control point ``first_kept_cp`` weighs ``(1 - u)^3 / 6`` at ``t_s1`` (u its
        fraction of the segment): with ``s1`` late in its segment nothing held that control point
        but the window's regularization, and it drifted (slow-1 seed 31: 1.3e4 m, then 1e5 m
        after a solve; once the offset moved ``t_s1`` to u = 0.97, keyframe ``s1`` was written
        45 cm off). The preintegration reads samples a little beyond ``t_s`` so that a bridged
        gap at that end is still covered; none when ``t_cut`` leaves it less than two samples.
        Replaces the group ``("imu", s.fid)``."""
        t_cut = min(float(layout.knot_time(first_kept_cp - 3)), s1.t_s)
        window.remove_tag(("imu", s.fid))
        if t_cut - s.t_s >= 2.0 / self.noise.rate_hz:
            t, w, acc = self.between(s.t_s - 2.0 / self.noise.rate_hz - self.max_bridge_s, t_cut + self.max_bridge_s)
            pim = fx.preintegrate(s.t_s, t_cut, t, w, acc, self.noise, b_s, self.gravity_m_s2)
            window.add(fx.spline_preintegration_factor(layout, s.t_s, t_cut, pim, bias_key(s.fid)), ("preint", s.fid))
        else:
            t_cut = s.t_s
        t, w, acc = self.between(t_cut, s1.t_s)
        if len(t):
            window.add_all(self._raw(layout, t, w, acc, s.t_s, s.fid), ("imu", s.fid))

    def _raw(self, layout, t, w, acc, t_bias_start_s: float, fid: int):
        return fx.spline_imu_factors(layout, t, w, acc, [t_bias_start_s], [bias_key(fid)], self.noise,
                                     self.gravity_m_s2)
