"""Test helper: an initialization result taken from the simulator's truth.

Starting the window from the truth isolates the sliding window (factors, keyframe policy,
marginalization) from the initializer: on noise-free data the estimate must then stay on the
truth. The estimator itself never reads ground truth; only tests use this.
"""

from __future__ import annotations

import numpy as np

from gtsam_rsvio.estimator.initialization.types import InitResult, LandmarkInit
from gtsam_rsvio.timeutil import to_rel_s


def truth_init(sim, frame_indices) -> tuple[InitResult, list]:
    seq = sim.sequence
    t0 = int(seq.imu.t_ns[0])
    frames = [seq.features[k] for k in frame_indices]
    ts = np.array([f.t_ns for f in frames], dtype=np.int64)
    ev = sim.spline.evaluate(to_rel_s(ts, t0))
    kb = int(np.searchsorted(seq.imu.t_ns, ts[0]))
    T = sim.T_B_C
    first: dict[int, int] = {}
    for j, f in enumerate(frames):
        for fid in f.feature_ids:
            first.setdefault(int(fid), j)
    ids, anchors, lam, p_W = [], [], [], []
    for fid, j in first.items():
        if fid not in sim.landmarks_W:
            continue
        ft = sim.frame_truth[frame_indices[j]]
        m = int(np.nonzero(ft.feature_ids == fid)[0][0])
        e = sim.spline.evaluate(ft.t_row_s[m])
        R_W_C = e.R_W_B[0] @ T[:3, :3]
        p_W_C = e.p_W_B[0] + e.R_W_B[0] @ T[:3, 3]
        p_C = R_W_C.T @ (sim.landmarks_W[fid] - p_W_C)
        ids.append(fid)
        anchors.append(j)
        lam.append(1.0 / p_C[2])
        p_W.append(sim.landmarks_W[fid])
    res = InitResult("truth", ts, ev.R_W_B, ev.p_W_B, ev.v_W_B, sim.imu_truth.bias_gyro_rad_s[kb],
                     sim.imu_truth.bias_acc_m_s2[kb], True, sim.config.gravity_m_s2, 1.0,
                     LandmarkInit(np.array(ids), np.array(p_W), np.array(anchors), np.array(lam)))
    return res, frames
