"""Camera models mapping the normalized image plane to raw (distorted) pixels and back.

``xy`` is a point on the normalized plane z = 1 of the camera frame C (``p_C[:2] / p_C[2]``);
``uv`` is the raw pixel (column u, row v), whose row fixes the rolling-shutter time.

- :class:`PinholeCamera`: ``uv = (fx x + cx, fy y + cy)``.
- :class:`RadTanCamera` (OpenCV / EuRoC ``radial-tangential``, gtsam ``Cal3DS2``):
  ``r2 = x^2 + y^2``, ``g = 1 + k1 r2 + k2 r2^2``,
  ``xd = g x + 2 p1 x y + p2 (r2 + 2 x^2)``, ``yd = g y + p1 (r2 + 2 y^2) + 2 p2 x y``.
- :class:`EquidistantCamera` (Kannala-Brandt, OpenCV fisheye, gtsam ``Cal3Fisheye``):
  ``r = |xy|``, ``theta = atan(r)``, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  ``xd = (theta_d / r) xy``.

All methods are vectorized over N points. ``undistort`` inverts ``distort`` by Newton's
method with the analytic 2x2 Jacobian (converges to < 1e-12 px in a few iterations inside the
image); points whose iteration does not converge come back as NaN and are counted by callers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError


@dataclass(frozen=True)
class CameraModel:
    """Base: intrinsics ``fx, fy, cx, cy`` in pixels, image ``width x height`` in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    # --- distortion on the normalized plane (overridden) ---
    def _distort_norm(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """xy (N,2) -> distorted normalized xd (N,2) and d xd / d xy (N,2,2)."""
        J = np.broadcast_to(np.eye(2), (xy.shape[0], 2, 2)).copy()
        return xy.copy(), J

    # --- public API ---
    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalized plane (N,2) -> raw pixels (N,2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        xd, _ = self._distort_norm(xy)
        return np.stack([self.fx * xd[:, 0] + self.cx, self.fy * xd[:, 1] + self.cy], axis=1)

    def distort_jacobian(self, xy: np.ndarray) -> np.ndarray:
        """d uv / d xy (N,2,2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        _, J = self._distort_norm(xy)
        return J * np.array([self.fx, self.fy])[None, :, None]

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Points in the camera frame (N,3) -> raw pixels (N,2); z <= 0 gives NaN."""
        p_C = np.atleast_2d(np.asarray(p_C, dtype=np.float64))
        z = p_C[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p_C[:, :2] / np.where(z > 0, z, np.nan)[:, None]
        return self.distort(xy)

    def undistort(self, uv: np.ndarray, iterations: int = 20, tol_px: float = 1e-10) -> np.ndarray:
        """Raw pixels (N,2) -> normalized plane (N,2); NaN where Newton did not converge."""
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        target = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=1)
        xy = target.copy()
        scale = max(self.fx, self.fy)
        for _ in range(iterations):
            xd, J = self._distort_norm(xy)
            r = xd - target
            if np.all(np.abs(r) * scale < tol_px):
                break
            step = np.linalg.solve(J, r[:, :, None])[:, :, 0]
            xy = xy - step
        xd, _ = self._distort_norm(xy)
        bad = ~(np.abs(xd - target).max(axis=1) * scale < 1e-6) | ~np.isfinite(xy).all(axis=1)
        xy[bad] = np.nan
        return xy

    def in_image(self, uv: np.ndarray, border_px: float = 0.0) -> np.ndarray:
        uv = np.atleast_2d(uv)
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= border_px) & (uv[:, 0] <= self.width - 1 - border_px)
            & (uv[:, 1] >= border_px) & (uv[:, 1] <= self.height - 1 - border_px)
        )

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def opencv_distortion(self) -> np.ndarray:
        """Coefficients for cv2 (``projectPoints``; ``cv2.fisheye`` for the equidistant model)."""
        return np.zeros(4)

    def to_gtsam(self):
        return gtsam.Cal3_S2(self.fx, self.fy, 0.0, self.cx, self.cy)

    def scaled(self, factor: float) -> "CameraModel":
        """The same camera at ``factor`` times the resolution (intrinsics scale, distortion not)."""
        kw = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("fx", "fy"):
            kw[k] = kw[k] * factor
        for k in ("cx", "cy"):
            kw[k] = (kw[k] + 0.5) * factor - 0.5
        kw["width"] = int(round(self.width * factor))
        kw["height"] = int(round(self.height * factor))
        return type(self)(**kw)


@dataclass(frozen=True)
class PinholeCamera(CameraModel):
    """Pinhole without distortion."""

    name: str = field(default="pinhole", init=False)


@dataclass(frozen=True)
class RadTanCamera(CameraModel):
    """Pinhole with radial-tangential distortion (k1, k2, p1, p2)."""

    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    name: str = field(default="radtan", init=False)

    def _distort_norm(self, xy):
        x, y = xy[:, 0], xy[:, 1]
        x2, y2, xy_ = x * x, y * y, x * y
        r2 = x2 + y2
        g = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        dg = self.k1 + 2.0 * self.k2 * r2  # dg/dr2
        xd = g * x + 2.0 * self.p1 * xy_ + self.p2 * (r2 + 2.0 * x2)
        yd = g * y + self.p1 * (r2 + 2.0 * y2) + 2.0 * self.p2 * xy_
        J = np.empty((xy.shape[0], 2, 2))
        J[:, 0, 0] = g + 2.0 * x2 * dg + 2.0 * self.p1 * y + 6.0 * self.p2 * x
        J[:, 0, 1] = 2.0 * xy_ * dg + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        J[:, 1, 0] = 2.0 * xy_ * dg + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        J[:, 1, 1] = g + 2.0 * y2 * dg + 6.0 * self.p1 * y + 2.0 * self.p2 * x
        return np.stack([xd, yd], axis=1), J

    def opencv_distortion(self):
        return np.array([self.k1, self.k2, self.p1, self.p2])

    def to_gtsam(self):
        return gtsam.Cal3DS2(self.fx, self.fy, 0.0, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2)


@dataclass(frozen=True)
class EquidistantCamera(CameraModel):
    """Pinhole with equidistant (Kannala-Brandt) distortion (k1..k4)."""

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    name: str = field(default="equidistant", init=False)

    def _distort_norm(self, xy):
        r2 = (xy * xy).sum(axis=1)
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        poly = 1.0 + t2 * (self.k1 + t2 * (self.k2 + t2 * (self.k3 + t2 * self.k4)))
        th_d = th * poly
        dth_d = poly + th * (2 * th) * (self.k1 + t2 * (2 * self.k2 + t2 * (3 * self.k3 + t2 * 4 * self.k4)))
        small = r < 1e-9
        rs = np.where(small, 1.0, r)
        s = np.where(small, 1.0, th_d / rs)  # th_d / r -> 1 as r -> 0
        # d s / d r = (dth_d/dr r - th_d) / r^2, dth_d/dr = dth_d/dth * 1/(1+r^2)
        ds_dr = np.where(small, 0.0, (dth_d / (1.0 + r2) * rs - th_d) / (rs * rs))
        xd = xy * s[:, None]
        J = np.empty((xy.shape[0], 2, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(small[:, None], 0.0, xy / rs[:, None])  # d r / d xy
        J[:, 0, 0] = s + xy[:, 0] * ds_dr * u[:, 0]
        J[:, 0, 1] = xy[:, 0] * ds_dr * u[:, 1]
        J[:, 1, 0] = xy[:, 1] * ds_dr * u[:, 0]
        J[:, 1, 1] = s + xy[:, 1] * ds_dr * u[:, 1]
        return xd, J

    def opencv_distortion(self):
        return np.array([self.k1, self.k2, self.k3, self.k4])

    def to_gtsam(self):
        return gtsam.Cal3Fisheye(self.fx, self.fy, 0.0, self.cx, self.cy, self.k1, self.k2, self.k3, self.k4)


def _finite_list(values, what: str, n: int | None = None) -> list[float]:
    """``values`` as finite floats (``n`` of them if given), else :class:`ConfigError`."""
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ConfigError(f"{what} {values!r}: not a number") from None
    if n is not None and len(out) != n:
        raise ConfigError(f"{what} {values!r}: need {n} intrinsics (fx, fy, cx, cy)" if what == "intrinsics"
                          else f"{what} {values!r}: need {n} numbers")
    if not all(np.isfinite(out)):
        raise ConfigError(f"{what} {out}: every value must be finite")
    return out


def make_camera(model: str, intrinsics, distortion, width: int, height: int) -> CameraModel:
    """Build a camera from dataset-style fields.

    ``model``: ``pinhole`` / ``none`` (no distortion), ``radtan`` / ``radial-tangential`` /
    ``plumb_bob``, ``equidistant`` / ``kannala-brandt`` / ``fisheye``. ``intrinsics``: fx, fy,
    cx, cy. ``distortion``: the model's coefficients (ignored / must be empty or zero for pinhole).
    Bad values (not 4 finite intrinsics, a focal length <= 0, a non-finite coefficient, an
    image size that is not two positive integers) raise :class:`ConfigError`.
    """
    fx, fy, cx, cy = _finite_list(intrinsics, "intrinsics", 4)
    if not (fx > 0 and fy > 0):
        raise ConfigError(f"focal lengths fx = {fx}, fy = {fy} must be positive")
    d = _finite_list(distortion if distortion is not None else [], "distortion coefficients")
    try:
        w, h = int(width), int(height)
        ok = w == width and h == height and w > 0 and h > 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ConfigError(f"image size {width!r} x {height!r} is not width x height in positive whole pixels")
    key = str(model).strip().lower().replace("_", "-")
    base = dict(fx=fx, fy=fy, cx=cx, cy=cy, width=w, height=h)
    if key in ("pinhole", "none", "") and not any(d):
        return PinholeCamera(**base)
    if key in ("radtan", "radial-tangential", "plumb-bob", "pinhole-radtan", "pinhole"):
        if len(d) not in (4, 5):
            raise ConfigError(f"radial-tangential distortion needs 4 coefficients (k1 k2 p1 p2), got {d}")
        if len(d) == 5 and d[4] != 0.0:
            raise ConfigError(f"radial-tangential k3 = {d[4]} is not supported (must be 0)")
        return RadTanCamera(**base, k1=d[0], k2=d[1], p1=d[2], p2=d[3])
    if key in ("equidistant", "kannala-brandt", "fisheye", "pinhole-equi", "pinhole-fisheye"):
        if len(d) != 4:
            raise ConfigError(f"equidistant distortion needs 4 coefficients (k1..k4), got {d}")
        return EquidistantCamera(**base, k1=d[0], k2=d[1], k3=d[2], k4=d[3])
    raise ConfigError(f"unknown camera model {model!r}")
