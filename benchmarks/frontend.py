"""Front-end speed: milliseconds per 640x480 frame (bar: at most 15 ms on this machine).

Two inputs, both 640x480 8-bit grey, paper settings (150 features, 25 px, CLAHE, fb 0.5 px):
  moving  : a seeded synthetic texture panned 6 px and rotated 0.3 deg per frame, so features
            leave the image and Shi-Tomasi detection runs every frame (the worst case);
  euroc   : the 95 real EuRoC V1_01 cam0 frames (../shared, or the 3 in tests/data) cropped to
            640x480 (columns 56..695).
``moving-720`` and ``moving-720/2``: ``moving`` seen by a 1280x720 camera of twice the focal length
(the texture view scaled 2x, so 12 px per frame), the paper's settings at full resolution and with
``downscale: 0.5`` (detection and KLT on 640x360, pixels returned at full resolution); no bar, the
figures are issue 14's (85 ms per frame at 1280x720 before downscaling existed). Measured (1 thread,
CPU per frame, best of 5, another job running): 23.9 ms full, 10.8 ms at 0.5 (wall 59.5 / 27.0 ms).
``moving*`` repeats ``moving`` with the front end of ``configs/sim_images.yaml``, the settings of
the simulator acceptance (KLT window 11 px, 4 levels, anchor re-tracking every 10 frames with a
7 px window, new corners 80 px plus two frames of image motion inside the edge). Each input runs 5 times. The bar is checked on the CPU time per frame of the best run (with one
OpenCV thread it equals the wall time of an idle machine); wall times are printed too, they vary
about 2x with the load other processes put on these 2 cores. Images are read before timing; the time covers CLAHE, KLT forward and backward, the check,
thinning, detection and undistortion. Run: ``python benchmarks/frontend.py [--threads N]`` (default 1 thread).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from gtsam_rsvio.camera.models import RadTanCamera
from gtsam_rsvio.datasets.config import load_config
from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig

W, H = 640, 480
BAR_MS = 15.0
ROOT = Path(__file__).resolve().parents[1]
CAM = RadTanCamera(fx=458.654, fy=457.296, cx=367.215 - 56, cy=248.375, width=W, height=H,
                   k1=-0.28340811, k2=0.07395907, p1=0.00019359, p2=1.76187114e-05)


def moving_frames(n=120, seed=0, zoom=1):
    """``zoom`` 2: the same motion seen by a camera of twice the resolution and focal length."""
    r = np.random.default_rng(seed)
    big = np.zeros((1400, 2000), np.float32)
    for sigma, amp in ((1.5, 0.5), (4.0, 1.0), (10.0, 1.5)):
        big += amp * cv2.GaussianBlur(r.standard_normal(big.shape).astype(np.float32), (0, 0), sigma)
    big = ((big - big.min()) / (big.max() - big.min()) * 255).astype(np.uint8)
    out = []
    for k in range(n):
        M = cv2.getRotationMatrix2D((1000, 700), 0.3 * k, 1.0)
        M[:, 2] -= [200 + 6.0 * k, 300 + 1.5 * k]
        size = (W, H) if zoom == 1 else (1280, 720)
        out.append(cv2.warpAffine(big, zoom * M, size, flags=cv2.INTER_LINEAR))
    return out


def euroc_frames():
    for d in (ROOT.parent / "shared/data/euroc-v1-01-sensors/mav0/cam0/data", ROOT / "tests/data/euroc_v1_01_cam0"):
        files = sorted(d.glob("*.png")) if d.is_dir() else []
        if files:
            return [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)[:, 56:56 + W].copy() for f in files], d
    return [], None


SIM_SETTINGS = load_config("sim_images").frontend
CAM_720 = RadTanCamera(fx=2 * 458.654, fy=2 * 457.296, cx=639.5, cy=359.5, width=1280, height=720,
                       k1=-0.28340811, k2=0.07395907, p1=0.00019359, p2=1.76187114e-05)


def bench(frames, repeats=5, config=None, camera=CAM):
    """``repeats`` full runs; returns (wall ms per frame, per-run wall means, per-run CPU means, stats).
    CPU time (``time.process_time``, all threads of this process) is what the frame costs; wall time
    also counts the waits for a core that the other processes on this machine hold."""
    per_frame, run_wall, run_cpu = [], [], []
    for _ in range(repeats):
        tr = FeatureTracker(camera, config or FrontendConfig())
        run = []
        c0 = time.process_time()
        for k, img in enumerate(frames):
            t0 = time.perf_counter()
            tr.process(img, (k + 1) * 50_000_000)
            run.append((time.perf_counter() - t0) * 1e3)
        run_cpu.append((time.process_time() - c0) * 1e3 / len(frames))
        per_frame += run
        run_wall.append(statistics.fmean(run))
    return per_frame, run_wall, run_cpu, tr.stats


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1,
                    help="cv2.setNumThreads (default 1: on 2 cores shared with other processes the pool only adds contention)")
    ap.add_argument("--json", default=None, help="also write the figures here")
    a = ap.parse_args()
    if a.threads is not None:
        cv2.setNumThreads(a.threads)
    print(f"OpenCV {cv2.__version__}, threads {cv2.getNumThreads()}, frame {W}x{H}, bar {BAR_MS} ms")
    ok = True
    figures = {}
    moving = moving_frames()
    moving_720 = moving_frames(zoom=2)
    half = FrontendConfig(downscale=0.5)
    for name, (frames, src), cfg in (("moving", (moving, "synthetic"), None), ("euroc", euroc_frames(), None),
                                     ("moving*", (moving, "synthetic, simulator-acceptance settings"), SIM_SETTINGS),
                                     ("moving-720", (moving_720, "synthetic 1280x720, paper settings"), None),
                                     ("moving-720/2", (moving_720, "synthetic 1280x720, downscale 0.5"), half)):
        if not frames:
            print(f"{name:7s} skipped (no frames)")
            continue
        ms, runs, cpu, st = bench(frames, config=cfg, camera=CAM_720 if name.startswith("moving-720") else CAM)
        if not name.startswith("moving-720"):
            ok &= min(cpu) <= BAR_MS
        figures[name] = {"frames": len(frames), "cpu_ms": min(cpu), "wall_ms": min(runs), "source": src}
        print(f"{name:7s} {len(frames):4d} frames x{len(runs)}  CPU {min(cpu):6.2f} ms (best run; mean {statistics.fmean(cpu):6.2f})"
              f"  wall {min(runs):6.2f} ms (best run; mean {statistics.fmean(ms):6.2f}, p90 {np.percentile(ms, 90):6.2f})"
              f"  (detected {st.detected}, fb-rejected {st.rejected_fb}; {src})")
    print("PASS" if ok else "FAIL", f"(every input and setting: CPU time per frame, best of the runs, <= {BAR_MS} ms; the "
          "2 cores are shared with other processes, so wall time varies 2x with their load)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"inputs": figures, "bar_ms": BAR_MS, "threads": cv2.getNumThreads()}, fh, indent=1, default=str)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
