"""Seconds to generate (simulate + write to disk) 60 s of each mode.

Bars (issue 3, 2-core machine): images at 640x480 under 120 s; features: no bar (reported).
Run: ``python benchmarks/simulate.py [--profile fast-1] [--duration 60] [--out DIR]``
(DIR defaults to a temporary folder, deleted afterwards).

Measured 2026-12-13 on the shared 2-core machine (load average 3-4 from other jobs), fast-1:
features 16.4 s (14.8 simulate + 1.6 write); images 59.1 s (bar 120 s); images with 5 ms
exposure blur (8 sub-samples per row) 75.8 s. Uncontended, one 640x480 frame renders in
~12-18 ms (2 numba threads) and its PNG (zlib level 1, Huffman only, ~210 KB) writes in ~6 ms.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from gtsam_rsvio.simulation import config_from_dict, simulate, write_sequence


def run(mode: str, profile: str, duration_s: float, out: Path, exposure_s: float = 0.0) -> tuple[float, dict]:
    cfg = config_from_dict({"profile": profile, "duration_s": duration_s, "mode": mode,
                            "effects": {"exposure_blur": exposure_s}})
    t0 = time.perf_counter()
    res = simulate(cfg)
    t1 = time.perf_counter()
    write_sequence(res, out, overwrite=True)
    t2 = time.perf_counter()
    return t2 - t0, {"simulate_s": t1 - t0, "write_s": t2 - t1, "frames": res.truth["frames"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="fast-1")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    tmp = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="simbench_"))
    try:
        # warm the numba caches (first compile is not part of the generation time)
        run("images", args.profile, 0.2, tmp / "warm")
        run("features", args.profile, 0.5, tmp / "warm")
        rows = []
        for mode, exposure, bar in (("features", 0.0, "-"), ("images", 0.0, "120"), ("images", 0.005, "-")):
            total, d = run(mode, args.profile, args.duration, tmp / f"{mode}_{exposure}", exposure)
            label = mode + (f" + {exposure * 1e3:g} ms exposure blur (8 sub-samples)" if exposure else "")
            rows.append(f"| {label} | {args.profile} | {args.duration:g} | {d['frames']} | "
                        f"{d['simulate_s']:.1f} | {d['write_s']:.1f} | {total:.1f} | {bar} |")
        print("| mode (640x480, 20 Hz camera, 200 Hz IMU) | profile | sequence s | frames | simulate s | write s | total s | bar s |")
        print("|---|---|---|---|---|---|---|---|")
        print("\n".join(rows))
    finally:
        if not args.out:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
