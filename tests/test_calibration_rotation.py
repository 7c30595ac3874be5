"""Calibration rotations at the loader boundary (issue 14, item 6): a rotation within 1e-5 of
orthonormal (max |R^T R - I|) is projected onto SO(3) with a warning naming the file; a worse one
is refused naming the file. The estimator's 1e-9 check (factors/visual.py) then always passes."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from gtsam_rsvio.datasets._io import check_rotation, project_rotation
from gtsam_rsvio.datasets.config import load_config
from gtsam_rsvio.datasets.euroc import read_kalibr_camchain
from gtsam_rsvio.errors import ConfigError, InputError
from gtsam_rsvio.factors.visual import Extrinsics

# TUM-RSVI cam1's camera -> IMU rotation as published, 6-7 digits (../shared/notes/datasets.md);
# max |R^T R - I| = 6.9e-7 (the figure issue 14 gives for configs/tum_rsvi.yaml)
R_TUM = np.array([[-0.00276873, -0.999936, -0.0110011],
                  [-0.999987, 0.00281495, -0.00418819],
                  [0.00421888, 0.0109894, -0.999931]])


def _ortho_err(R):
    return float(np.abs(R.T @ R - np.eye(3)).max())


def _camchain(path, R_C_B, p=(0.1, 0.0, -0.05)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_C_B, p
    rows = "\n".join(f"  - [{', '.join(f'{x:.8f}' for x in row)}]" for row in T)
    path.write_text("cam0:\n  T_cam_imu:\n" + rows + "\n  camera_model: pinhole\n  distortion_model: radtan\n"
                    "  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n  intrinsics: [400.0, 400.0, 320.0, 240.0]\n"
                    "  resolution: [640, 480]\n  rostopic: /cam0/image_raw\n")
    return path


def test_projection_is_the_nearest_rotation():
    assert 5e-7 < _ortho_err(R_TUM) < 1e-6
    R = project_rotation(R_TUM)
    assert _ortho_err(R) < 1e-14 and np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    # the nearest rotation moves the matrix by about the non-orthonormality (here < 1e-6)
    assert np.abs(R - R_TUM).max() < 1e-6
    # a rotation orthonormal to double precision is unchanged
    Q = project_rotation(R)
    np.testing.assert_allclose(Q, R, atol=1e-15)


def test_tum_rsvi_config_is_projected_with_a_warning_and_passes_the_estimator_check(caplog):
    with caplog.at_level(logging.WARNING):
        cfg = load_config("tum_rsvi")
    T = cfg.calibration.T_B_C
    assert _ortho_err(T[:3, :3]) < 1e-14
    assert any("tum_rsvi.yaml" in r.getMessage() and "projected onto SO(3)" in r.getMessage() for r in caplog.records)
    Extrinsics.from_any(T)                              # the 1e-9 invariant holds
    with pytest.raises(ConfigError, match="R_B_C is not a rotation matrix"):
        Extrinsics.from_any(np.block([[R_TUM, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))


def test_camchain_written_to_8_digits_is_projected(tmp_path, caplog):
    # a random rotation written to 8 decimals: about 1e-8 .. 1e-7 from orthonormal
    from scipy.spatial.transform import Rotation

    R_C_B = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    p = _camchain(tmp_path / "camchain.yaml", R_C_B)
    with caplog.at_level(logging.WARNING):
        T_B_C = read_kalibr_camchain(p, "cam0")["T_B_C"]
    assert any(str(p) in r.getMessage() for r in caplog.records)
    assert _ortho_err(T_B_C[:3, :3]) < 1e-14
    np.testing.assert_allclose(T_B_C[:3, :3], R_C_B.T, atol=1e-8)      # 8 written decimals
    Extrinsics.from_any(T_B_C)


@pytest.mark.parametrize("scale, ok", [(1 + 4e-6, True), (1 + 2e-5, False)])
def test_tolerance_is_1e_5(tmp_path, scale, ok):
    # scaling one column by s gives max |R^T R - I| = s^2 - 1 ~ 2 (s - 1): 8e-6 projected, 4e-5 refused
    R = np.eye(3)
    R[:, 0] *= scale
    p = _camchain(tmp_path / "camchain.yaml", R)
    if ok:
        T = read_kalibr_camchain(p, "cam0")["T_B_C"]
        np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)
    else:
        with pytest.raises(InputError, match=r"camchain.yaml: cam0.T_cam_imu: rotation block is not a rotation "
                                             r"matrix \(max \|R\^T R - I\| = 4e-05"):
            read_kalibr_camchain(p, "cam0")


def test_reflection_is_refused_naming_the_file(tmp_path):
    p = _camchain(tmp_path / "camchain.yaml", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="camchain.yaml: cam0.T_cam_imu: rotation block"):
        read_kalibr_camchain(p, "cam0")
    with pytest.raises(InputError, match="x.yaml: T: rotation block"):
        check_rotation(np.diag([1.0, -1.0, 1.0, 1.0]), "T", "x.yaml")


def test_config_file_beyond_tolerance_is_a_config_error_naming_it(tmp_path):
    from pathlib import Path

    text = Path(load_config("tum_rsvi").path).read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("-0.999936,", "-0.9999,"))
    with pytest.raises(ConfigError, match=r"bad.yaml: camera.T_B_C: rotation block is not a rotation matrix"):
        load_config(bad)
