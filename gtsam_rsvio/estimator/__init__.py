"""The Ctrl-VIO estimator: initialization (``estimator.initialization``), the continuous-time
sliding window, keyframe policy and marginalization (paper sections III-D and III-E)."""
