"""Model discovery (issue 7): test estimator residuals for unmodelled effects, and the real-data
study of where the simulator departs from measured data.

    from gtsam_rsvio.diagnose import diagnose_sequence, write_report
    report = diagnose_sequence(seq)            # runs Ctrl-VIO, tests the catalogue, re-runs
    write_report(report, "out/diag")           # report.json + report.md

Modules: :mod:`.visual` (camera-side residuals with landmarks profiled out), :mod:`.imu`
(IMU residuals, spectra, Allan deviation), :mod:`.catalogue` (tests, thresholds, corrections),
:mod:`.reference` (the estimator's or the ground-truth trajectory), :mod:`.joint` (every
calibration-like parameter refined together, with its covariance and separability; ``--joint``),
:mod:`.run` (the pipeline),
:mod:`.study` (EuRoC V1_01 measured vs simulated).
"""

from gtsam_rsvio.diagnose.run import DiagnoseConfig, diagnose_sequence, write_report  # noqa: F401
