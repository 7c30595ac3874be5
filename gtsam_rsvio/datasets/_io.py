"""Shared, strict readers for the text files of every dataset layout.

Every reader names the file and the 1-based line of the first bad record and raises
:class:`~gtsam_rsvio.errors.InputError`: a malformed number, a wrong number of columns, a
NaN or inf, a timestamp that is not strictly increasing. Lines that are empty or start with
``#`` (headers, comments) are skipped; nothing else is ever skipped silently.

Time conversion happens here, at the boundary, and only here: integer nanosecond fields are
parsed as integers, seconds-as-double fields are parsed from their decimal text exactly
(``decimal.Decimal``) and rounded to the nearest nanosecond, so no absolute time ever passes
through a float64 (``conventions.md``).
"""

from __future__ import annotations

import math
import re
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
import yaml

from gtsam_rsvio.errors import InputError
from gtsam_rsvio.rotations import quat_wxyz_to_rot



def parse_ns(text: str, path, line: int) -> int:
    """An integer nanosecond stamp (EuRoC/ASL). Rejects floats, signs other than '-' and junk."""
    s = text.strip()
    if not re.fullmatch(r"-?\d{1,20}", s):
        raise InputError(f"timestamp {s!r} is not an integer number of nanoseconds", path, line)
    v = int(s)
    if not (-(2**63) <= v < 2**63):
        raise InputError(f"timestamp {s!r} does not fit int64 nanoseconds", path, line)
    return v


def parse_seconds_ns(text: str, path, line: int) -> int:
    """Seconds written as a decimal double (``1403715273.2621431``, ``1.5e9``) -> int64 ns,
    parsed exactly from the text (no float64 rounding of the absolute time)."""
    return parse_time_ns(text, "s", path, line)


_UNIT_NS = {"s": Decimal(1_000_000_000), "ms": Decimal(1_000_000), "us": Decimal(1_000)}
TIME_UNITS = ("ns", "us", "ms", "s")


def parse_time_ns(text: str, unit: str, path, line: int) -> int:
    """A time field in ``unit`` (``ns`` integer; ``us``/``ms``/``s`` decimal) -> int64 ns."""
    if unit == "ns":
        return parse_ns(text, path, line)
    if unit not in _UNIT_NS:
        raise ValueError(f"time unit must be one of {TIME_UNITS}, not {unit!r}")
    s = text.strip()
    try:
        d = Decimal(s)
    except InvalidOperation:
        raise InputError(f"time {s!r} is not a number of {unit}", path, line) from None
    if not d.is_finite():
        raise InputError(f"time {s!r} is not finite", path, line)
    if abs(d.adjusted()) > 30:  # beyond int64 ns anyway; keeps Decimal from overflowing
        raise InputError(f"time {s!r} {unit} does not fit int64 nanoseconds", path, line)
    v = int((d * _UNIT_NS[unit]).to_integral_value())
    if not (-(2**63) <= v < 2**63):
        raise InputError(f"time {s!r} {unit} does not fit int64 nanoseconds", path, line)
    return v


def parse_float(text: str, path, line: int, what: str = "value") -> float:
    s = text.strip()
    try:
        v = float(s)
    except ValueError:
        raise InputError(f"{what} {s!r} is not a number", path, line) from None
    if not math.isfinite(v):
        raise InputError(f"{what} {s!r} is not finite", path, line)
    return v


def iter_records(path, delimiter: str | None = ",", header: str | None = None):
    """Yield ``(line_number, fields)`` for each data line of a text table.

    ``delimiter=None`` splits on whitespace. Empty lines and ``#`` lines are skipped, and so are
    lines starting with ``header`` (a column-name line without ``#``, e.g. ``Timestamp``). A file
    that cannot be decoded as UTF-8 text is an :class:`InputError` naming the line.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file missing", path)
    with open(path, "rb") as fh:
        for i, raw in enumerate(fh, start=1):
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise InputError("line is not UTF-8 text (binary data or a corrupted file?)", path, i) from None
            if i == 1:
                text = text.lstrip("\ufeff")  # byte-order mark of spreadsheet-saved csv files
            text = text.strip()
            if not text or text.startswith("#") or (header is not None and text.startswith(header)):
                continue
            if "\x00" in text:
                raise InputError("line contains a NUL byte (corrupted file?)", path, i)
            fields = text.split(delimiter) if delimiter is not None else text.split()
            yield i, [f.strip() for f in fields]


def read_time_table(path, n_values: int, *, time_unit: str = "ns", delimiter: str | None = ",",
                    time_col: int = 0, value_cols: list[int] | None = None, n_fields: int | None = None,
                    strictly_increasing: bool = True, allow_empty: bool = False, min_fields: bool = False,
                    header: str | None = None):
    """A table of a time column and ``n_values`` float columns.

    Returns ``(t_ns int64 (N,), values float64 (N, n_values), lines int (N,))``.
    ``time_unit``: ``"ns"`` (integer) or ``"us"``/``"ms"``/``"s"`` (decimal). ``value_cols``: the
    field indices of the values (default: the fields after ``time_col``); ``n_fields``: the
    number of fields a line must have (default ``1 + n_values``; at least that many with
    ``min_fields``); ``header``: see :func:`iter_records`.
    """
    if value_cols is None:
        value_cols = [c for c in range(n_values + 1) if c != time_col][:n_values]
    if n_fields is None:
        n_fields = 1 + n_values
    ts: list[int] = []
    vals: list[list[float]] = []
    lines: list[int] = []
    for ln, f in iter_records(path, delimiter, header):
        if len(f) != n_fields and not (min_fields and len(f) >= n_fields):
            raise InputError(f"expected {'at least ' if min_fields else ''}{n_fields} columns, found {len(f)}", path, ln)
        t = parse_time_ns(f[time_col], time_unit, path, ln)
        if strictly_increasing and ts:
            if t == ts[-1]:
                raise InputError(f"duplicate timestamp {f[time_col]}", path, ln)
            if t < ts[-1]:
                raise InputError(f"timestamp {f[time_col]} is earlier than the previous line's", path, ln)
        ts.append(t)
        vals.append([parse_float(f[c], path, ln, f"column {c + 1}") for c in value_cols])
        lines.append(ln)
    if not ts and not allow_empty:
        raise InputError("no data lines", path)
    return (np.array(ts, dtype=np.int64), np.array(vals, dtype=np.float64).reshape(len(ts), n_values),
            np.array(lines, dtype=np.int64))


class _Loader(yaml.SafeLoader):
    pass


# OpenCV-style YAML (``%YAML:1.0`` and ``!!opencv-matrix``) is read by dropping the directive
# and treating the opencv tags as plain mappings.
_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", lambda ld, node: ld.construct_mapping(node, deep=True))
_Loader.add_multi_constructor("!", lambda ld, suffix, node: (
    ld.construct_mapping(node, deep=True) if isinstance(node, yaml.MappingNode)
    else ld.construct_sequence(node, deep=True) if isinstance(node, yaml.SequenceNode)
    else ld.construct_scalar(node)))


# PyYAML implements YAML 1.1, whose floats need a dot: ``29e-6`` and ``1E-3`` would be read as
# strings. Calibration files written by hand, by yaml-cpp or by OpenCV use that form, so the
# YAML 1.2 float syntax (exponent without a dot, unsigned exponent) is accepted as well.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def read_yaml(path) -> dict:
    """A YAML mapping; OpenCV's ``%YAML:1.0`` first line is accepted. Errors name the line."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file missing", path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", path) from None
    lines = text.splitlines()
    lines = ["" if ln.lstrip().startswith("%YAML") else ln for ln in lines]
    try:
        data = yaml.load("\n".join(lines), Loader=_Loader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        raise InputError(f"invalid YAML: {getattr(err, 'problem', err)}", path,
                         None if mark is None else mark.line + 1) from None
    except (ValueError, TypeError, RecursionError) as err:
        raise InputError(f"invalid YAML: {err}", path) from None
    if not isinstance(data, dict):
        raise InputError("expected a YAML mapping at the top level", path)
    return data


def yaml_get(data: dict, dotted: str, path, *, required: bool = True, default=None):
    """``data['a']['b']`` for ``'a.b'``; a missing required key names the file and the key."""
    cur = data
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            if required:
                raise InputError(f"missing key {dotted!r}", path)
            return default
        cur = cur[part]
    return cur


def yaml_floats(data: dict, dotted: str, path, n: int | None = None, *, required: bool = True):
    """A list of finite floats under ``dotted`` (``n`` of them if given)."""
    v = yaml_get(data, dotted, path, required=required)
    if v is None:
        if required:
            raise InputError(f"key {dotted!r} has no value", path)
        return None
    if isinstance(v, dict) and "data" in v:  # opencv-matrix / EuRoC T_BS
        v = v["data"]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v]
    if not isinstance(v, list):
        raise InputError(f"key {dotted!r}: expected a list of numbers, found {v!r}", path)
    flat = []
    for x in v:
        flat.extend(x if isinstance(x, list) else [x])
    out = []
    for x in flat:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise InputError(f"key {dotted!r}: {x!r} is not a number", path)
        if not math.isfinite(float(x)):
            raise InputError(f"key {dotted!r}: {x!r} is not finite", path)
        out.append(float(x))
    if n is not None and len(out) != n:
        raise InputError(f"key {dotted!r}: expected {n} numbers, found {len(out)}", path)
    return out


def yaml_float(data: dict, dotted: str, path, *, required: bool = True, default=None):
    v = yaml_get(data, dotted, path, required=required, default=default)
    if v is None:
        if required:
            raise InputError(f"key {dotted!r} has no value", path)
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"key {dotted!r}: {v!r} is not a number", path)
    if not math.isfinite(float(v)):
        raise InputError(f"key {dotted!r}: {v!r} is not finite", path)
    return float(v)


#: max abs of ``R^T R - I`` up to which a calibration rotation is projected onto SO(3) (a
#: rotation written to 8 digits is about 1e-6 off); beyond it the file is refused
ROTATION_PROJECT_TOL = 1e-5
#: below this, a rotation is orthonormal to double precision and left as written
_ROTATION_EXACT_TOL = 1e-12


def project_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``R`` in the Frobenius norm: ``U diag(1, 1, det(U V^T)) V^T`` from
    the SVD ``R = U S V^T`` (det +1 by construction)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return U @ D @ Vt


def check_rotation(T: np.ndarray, what: str, path, tol: float = ROTATION_PROJECT_TOL) -> np.ndarray:
    """A 4x4 rigid transform whose rotation block is orthonormal with det +1, returned with that
    block projected onto SO(3) (:func:`project_rotation`).

    The one place where calibration rotations enter: ``e = max |R^T R - I|``; ``e <= tol``
    (default :data:`ROTATION_PROJECT_TOL`) is projected, with a warning naming the file when
    ``e`` is above double-precision noise (the estimator checks orthonormality to 1e-9 as an
    internal invariant); a larger ``e`` or ``det R < 0`` is an :class:`InputError` naming the
    file. Always use the returned matrix."""
    import logging

    T = np.array(T, dtype=np.float64)
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if not err <= tol or np.linalg.det(R) < 0:
        raise InputError(f"{what}: rotation block is not a rotation matrix (max |R^T R - I| = {err:.2g}, "
                         f"det {np.linalg.det(R):.6g}; up to {tol:g} is projected onto SO(3))", path)
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError(f"{what}: last row must be [0 0 0 1]", path)
    if err > _ROTATION_EXACT_TOL:
        logging.getLogger(__name__).warning(
            "%s: %s: rotation is %.2g from orthonormal (max |R^T R - I|); projected onto SO(3)", path, what, err)
        T[:3, :3] = project_rotation(R)
    return T


def pose_from_quat_xyzw(q_xyzw, p) -> np.ndarray:
    """4x4 from a Hamilton quaternion in x, y, z, w order and a translation."""
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (abs(n - 1.0) < 1e-3):
        raise ValueError(f"quaternion norm {n} is not 1")
    R = quat_wxyz_to_rot(np.array([w, x, y, z]))[0]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(p, dtype=float)
    return T


def normalize_quats_wxyz(q_wxyz: np.ndarray, lines: np.ndarray, path, tol: float = 1e-2) -> np.ndarray:
    """Unit quaternions (N,4); a row whose norm is off by more than ``tol`` is an error."""
    n = np.linalg.norm(q_wxyz, axis=1)
    bad = np.flatnonzero(~(np.abs(n - 1.0) <= tol))
    if bad.size:
        raise InputError(f"quaternion norm {n[bad[0]]:.6g} is not 1", path, int(lines[bad[0]]))
    return q_wxyz / n[:, None]
