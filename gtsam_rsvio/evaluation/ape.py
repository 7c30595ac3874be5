"""Absolute pose error of an estimated trajectory against ground truth, through evo.

Association by timestamp (evo ``sync.associate_trajectories``, nearest time within
``max_diff_s``), alignment, then evo's ``metrics.APE`` on the translation part:

- ``se3``: evo's Umeyama alignment without scale (6 DoF);
- ``sim3``: with scale (7 DoF);
- ``posyaw``: 4 DoF, the unobservable directions of VIO (position and yaw about gravity, z).
  evo has no 4-DoF alignment, so it is solved here in closed form on the associated positions:
  with centred positions a_n (estimate) and b_n (truth),
  ``yaw = atan2(sum(a_x b_y - a_y b_x), sum(a_x b_x + a_y b_y))``, ``t = mean(b) - Rz(yaw) mean(a)``;
  evo then applies the transform and computes the APE unaligned.

Absolute times enter evo as float seconds relative to the ground truth's first stamp (an
epoch time as float64 resolves only ~0.2 us; the relative one resolves ~1e-15 s).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets.sequence import GroundTruth
from gtsam_rsvio.errors import InputError, RsvioError

ALIGNMENTS = ("se3", "posyaw", "sim3")


def read_tum_ns(path) -> GroundTruth:
    """A TUM trajectory ``t x y z qx qy qz qw`` (t in seconds, parsed exactly to int64 ns)."""
    from gtsam_rsvio.datasets._io import normalize_quats_wxyz, read_time_table

    t, v, lines = read_time_table(path, 7, time_unit="s", delimiter=None)
    q_wxyz = normalize_quats_wxyz(v[:, [6, 3, 4, 5]], lines, path)
    return GroundTruth(t_ns=t, p_W_B=v[:, 0:3].copy(), q_W_B_wxyz=q_wxyz)


def load_groundtruth(path) -> GroundTruth:
    """Ground truth from a TUM file, an EuRoC/ASL csv, a ZJU/SenseTime csv or a dataset folder."""
    p = Path(path)
    if not p.exists():
        raise InputError("ground truth file or folder missing", p)
    if p.is_file() and p.suffix in (".csv", ".bag"):
        from gtsam_rsvio.datasets.detect import detect_format

        try:
            fmt = detect_format(p)
        except InputError:
            fmt = None
        if fmt in ("eqvio", "rosbag"):  # a whole dataset in one file
            from gtsam_rsvio.datasets.detect import load_sequence

            seq = load_sequence(p, fmt)
            if seq.groundtruth is None:
                raise InputError("this dataset has no ground truth", p)
            return seq.groundtruth
    if p.is_dir():
        from gtsam_rsvio.datasets.detect import load_sequence

        seq = load_sequence(p)
        if seq.groundtruth is None:
            raise InputError("this dataset has no ground truth", p)
        return seq.groundtruth
    with open(p, "r", errors="replace") as fh:
        first = ""
        for line in fh:
            if line.strip() and not line.startswith("#"):
                first = line
                break
    if "," not in first:
        return read_tum_ns(p)
    from gtsam_rsvio.datasets.common import read_groundtruth_euroc

    n = len(first.split(","))
    if n in (8, 17):
        try:
            return read_groundtruth_euroc(p)
        except InputError:
            if n != 8:
                raise
    from gtsam_rsvio.datasets.zju import read_zju_groundtruth

    return read_zju_groundtruth(p)


def _to_evo(gt: GroundTruth, t0_ns: int):
    from evo.core.trajectory import PoseTrajectory3D

    t_rel = (gt.t_ns - np.int64(t0_ns)).astype(np.float64) * 1e-9
    return PoseTrajectory3D(positions_xyz=np.asarray(gt.p_W_B, dtype=float),
                            orientations_quat_wxyz=np.asarray(gt.q_W_B_wxyz, dtype=float),
                            timestamps=t_rel)


def posyaw_alignment(p_est: np.ndarray, p_gt: np.ndarray) -> np.ndarray:
    """4x4 transform (yaw about z, translation) minimising sum |T p_est - p_gt|^2."""
    a = p_est - p_est.mean(axis=0)
    b = p_gt - p_gt.mean(axis=0)
    yaw = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = p_gt.mean(axis=0) - T[:3, :3] @ p_est.mean(axis=0)
    return T


def associate_align(estimate: GroundTruth, groundtruth: GroundTruth, align: str = "se3",
                    max_diff_s: float = 0.01):
    """evo ``(reference, estimate)`` trajectories, associated by time, the estimate aligned.

    Times are seconds relative to the ground truth's first stamp. Used by :func:`compute_ape`
    and by the benchmark's trajectory plots (the same alignment for both).
    """
    from evo.core import sync

    if align not in ALIGNMENTS:
        raise RsvioError(f"alignment must be one of {ALIGNMENTS}, not {align!r}")
    t0 = int(groundtruth.t_ns[0])
    est = _to_evo(estimate, t0)
    ref = _to_evo(groundtruth, t0)
    try:
        ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff_s)
    except Exception as err:  # evo raises its own SyncException
        raise RsvioError(f"cannot associate the estimate with the ground truth: {err}") from err
    if est.num_poses < 3:
        raise RsvioError(f"only {est.num_poses} poses associate with the ground truth")
    if align == "posyaw":
        est.transform(posyaw_alignment(est.positions_xyz, ref.positions_xyz))
    else:
        est.align(ref, correct_scale=(align == "sim3"))
    return ref, est


def compute_ape(estimate: GroundTruth, groundtruth: GroundTruth, align: str = "se3",
                max_diff_s: float = 0.01) -> dict:
    """APE statistics (m) of ``estimate`` against ``groundtruth`` after ``align``."""
    from evo.core import metrics

    ref, est = associate_align(estimate, groundtruth, align, max_diff_s)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    stats = ape.get_all_statistics()
    return {
        "align": align,
        "n_poses": int(est.num_poses),
        "rmse_m": float(stats["rmse"]),
        "mean_m": float(stats["mean"]),
        "median_m": float(stats["median"]),
        "max_m": float(stats["max"]),
        "std_m": float(stats["std"]),
    }


def segment_apes(estimate: GroundTruth, groundtruth: GroundTruth, t_seg_ns: np.ndarray, seg: np.ndarray,
                 align: str = "se3") -> list[dict]:
    """APE of each trajectory segment aligned on its own: ``[{"segment", "n_poses", "rmse_m"}]``
    (``rmse_m`` None for a segment with fewer than 3 associated poses). ``t_seg_ns, seg``: the
    run's ``segments.csv``; a pose takes the segment of its stamp.

    The whole file's APE under one alignment adds, to these, the offsets between segments: what
    the motion hidden by an IMU gap moved a later segment by (``estimator/outputs.py``)."""
    order = np.argsort(t_seg_ns, kind="stable")
    t_seg_ns, seg = np.asarray(t_seg_ns)[order], np.asarray(seg)[order]
    i = np.searchsorted(t_seg_ns, estimate.t_ns)
    known = (i < len(t_seg_ns)) & (t_seg_ns[np.minimum(i, len(t_seg_ns) - 1)] == estimate.t_ns)
    of_pose = np.where(known, seg[np.minimum(i, len(seg) - 1)], -1)
    out = []
    for k in np.unique(of_pose[of_pose >= 0]):
        m = of_pose == k
        part = GroundTruth(estimate.t_ns[m], estimate.p_W_B[m], estimate.q_W_B_wxyz[m])
        try:
            r = compute_ape(part, groundtruth, align)
            out.append({"segment": int(k), "n_poses": r["n_poses"], "rmse_m": r["rmse_m"]})
        except RsvioError:      # too few poses associate
            out.append({"segment": int(k), "n_poses": int(m.sum()), "rmse_m": None})
    return out


def evaluate_run(run_dir, gt_path, align: str = "se3", which: str = "keyframes") -> dict:
    """APE of ``RUN_DIR/<which>.tum``; writes ``RUN_DIR/ape.json`` and returns its content.
    With more than one trajectory segment in ``segments.csv``, ``"segments"`` holds each one's
    APE aligned on its own (:func:`segment_apes`)."""
    run = Path(run_dir)
    est_path = run / f"{which}.tum"
    if not est_path.is_file():
        raise InputError(f"no {which}.tum in the run folder", run)
    estimate, groundtruth = read_tum_ns(est_path), load_groundtruth(gt_path)
    result = compute_ape(estimate, groundtruth, align)
    result.update({"estimate": str(est_path), "groundtruth": str(gt_path)})
    seg_path = run / "segments.csv"
    if seg_path.is_file():
        table = np.loadtxt(seg_path, delimiter=",", skiprows=1, dtype=np.int64, ndmin=2)
        if table.size and len(np.unique(table[:, 1])) > 1:
            result["segments"] = segment_apes(estimate, groundtruth, table[:, 0], table[:, 1], align)
    from gtsam_rsvio.estimator.outputs import write_atomic

    write_atomic(run / "ape.json", json.dumps(result, indent=2))
    return result
