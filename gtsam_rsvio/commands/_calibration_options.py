"""The calibration-file options ``run`` and ``diagnose`` share: ``--camchain``, ``--imu-yaml``,
``--camera`` (passed to :func:`~gtsam_rsvio.datasets.detect.load_sequence` as ``camchain``,
``imu_yaml``, ``camera``)."""

from __future__ import annotations

import click


def calibration_options(fn):
    """Decorate a command with the three options (keyword names ``camchain``, ``imu_yaml``, ``camera``)."""
    fn = click.option("--camera", default=None,
                      help="Camera: a name (cam0, cam1) or, with --camchain, the entry's rostopic. Default: the "
                           "config's dataset.camera, else the camchain's only entry, else the layout's own.")(fn)
    fn = click.option("--imu-yaml", "imu_yaml", default=None, type=click.Path(exists=True, dir_okay=False),
                      help="Kalibr imu.yaml (noise densities, random walks, update_rate); overrides the dataset's "
                           "files and --config.")(fn)
    fn = click.option("--camchain", default=None, type=click.Path(exists=True, dir_okay=False),
                      help="Kalibr camchain (camchain.yaml, camchain-imucam*.yaml) for the camera calibration, any "
                           "dataset format including bags; overrides the dataset's files and --config.")(fn)
    return fn
