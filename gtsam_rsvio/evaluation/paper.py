"""Published figures of the Ctrl-VIO paper (Lang, Lv et al., RA-L 2022), printed beside ours.

Values are transcribed from the paper's tables (``../shared/seed``): APE RMSE in metres, line
delay in microseconds, runtime in milliseconds. ``None`` is the paper's "-" (failure).
"""

from __future__ import annotations

# Table I: WHU-RSVI, APE RMSE (m)
WHU_METHODS = ("OKVIS", "VINS-Mono", "ORB-SLAM3", "RS-VINS-Mono", "Ctrl-VIO", "Ctrl-VIO-margIMU")
TABLE_I = {
    "fast-1": (0.539, 0.435, 0.477, 0.149, 0.034, 0.133),
    "medium-1": (0.472, 0.242, 0.074, 0.133, 0.058, 0.106),
    "slow-1": (0.415, 0.267, 0.068, 0.148, 0.061, 0.257),
    "fast-2": (0.492, 0.572, 0.061, 0.125, 0.027, 0.077),
    "medium-2": (0.184, 0.214, 0.067, 0.083, 0.064, 0.092),
    "slow-2": (0.168, 0.074, 0.031, 0.085, 0.068, 0.084),
}

# Table II: calibrated line delay on WHU-RSVI (truth 69.44 us): (mean, std, error) in us
TABLE_II_TRUTH_US = 69.44
LAST_WINDOW_S = 5.0   # Table II reports the line delay over the last 5 s of each run
TABLE_II = {
    "fast-1": (69.46, 0.55, 0.02),
    "medium-1": (71.50, 0.31, 2.06),
    "slow-1": (70.81, 0.15, 1.37),
    "fast-2": (67.89, 0.41, -1.55),
    "medium-2": (72.06, 0.39, 2.62),
    "slow-2": (72.45, 0.48, 3.01),
}

# Table III: TUM-RSVI, RS data, APE RMSE (m), seq01..seq10
TUM_SEQUENCES = tuple(f"seq{k:02d}" for k in range(1, 11))
TABLE_III_RS = {
    "RS-VINS-Mono": (0.129, 0.102, 0.075, 0.049, 0.071, 0.115, 0.102, 0.060, 0.146, 0.189),
    "RS-VI-DSO": (0.040, 0.044, 0.028, 0.079, 0.049, 0.017, 0.075, 0.168, 0.168, 0.246),
    "Ctrl-VIO": (0.027, 0.033, 0.047, 0.042, 0.041, 0.054, 0.057, 0.058, 0.062, 0.079),
    "Ctrl-VIO-margIMU": (0.065, 0.049, 0.048, 0.046, 0.069, 0.039, 0.083, 0.067, 0.097, 0.128),
    "OKVIS (RS data)": (0.895, 0.641, 0.435, 0.216, 0.301, 0.576, 0.246, 0.185, 1.002, 1.683),
    "VINS-Mono (RS data)": (114.710, 2.230, 72.850, 53.130, 122.690, 1.570, 155.930, 0.409, 130.950, 159.910),
    "ORB-SLAM3 (RS data)": (2.100, None, 0.601, 0.204, 0.269, 0.936, 0.260, 0.365, None, None),
}

# Table IV: SenseTime-RSVI A0..A7, APE RMSE (m)
SENSETIME_SEQUENCES = tuple(f"A{k}" for k in range(8))
TABLE_IV = {
    "A0": (0.072, 0.075, 0.089, 0.062, 0.068, 0.065),
    "A1": (0.088, 0.161, 0.071, 0.044, 0.036, 0.034),
    "A2": (0.068, 0.057, 0.107, 0.045, 0.047, 0.039),
    "A3": (0.023, 0.024, 0.024, 0.016, 0.016, 0.015),
    "A4": (0.147, 0.022, 0.028, 0.018, 0.017, 0.030),
    "A5": (0.078, 0.050, 0.080, 0.059, 0.046, 0.046),
    "A6": (0.064, 0.027, 0.045, 0.022, 0.019, 0.018),
    "A7": (0.047, 0.020, 0.032, 0.012, 0.011, 0.016),
}

# Table V: runtime on TUM-RSVI seq1 (i7-8700), mean (std) ms
TABLE_V = {
    "RS-VINS-Mono": {"frontend": (27.74, 16.24), "optimization": (18.96, 10.29), "marginalization": (3.72, 4.22)},
    "Ctrl-VIO": {"frontend": (27.31, 16.89), "optimization": (123.01, 111.96), "marginalization": (11.07, 12.43)},
}
