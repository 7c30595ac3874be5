"""``gtsam-rsvio readout CLIP --format gyro-frames|mars --out DIR``: a rolling-shutter camera's
readout time, camera-gyro offset and rotation from a phone clip (gyro + video, no ground truth;
:mod:`gtsam_rsvio.diagnose.gyro_readout`)."""

from __future__ import annotations

import click

from gtsam_rsvio.commands._types import NON_NEGATIVE, POSITIVE, POSITIVE_INT


@click.command()
@click.argument("clip", type=click.Path(exists=True, file_okay=False))
@click.option("--format", "fmt", type=click.Choice(("gyro-frames", "mars")), required=True, help="The recorder's layout.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--intrinsics", nargs=4, type=POSITIVE, default=None, metavar="FX FY CX CY",
              help="Pinhole intrinsics [px] (gyro-frames stores none; mars stores fx, fy).")
@click.option("--readout-axis", type=click.Choice(("v", "-v", "u", "-u")), default="v", show_default=True,
              help="Image axis the sensor reads along (v: rows top to bottom).")
@click.option("--mask", "mask_path", default=None, type=click.Path(exists=True, dir_okay=False),
              help="8-bit mask image, nonzero = usable (e.g. without a dashboard that moves with the camera).")
@click.option("--max-features", type=POSITIVE_INT, default=300, show_default=True)
@click.option("--readout-ms", "readout_ms", type=NON_NEGATIVE, multiple=True,
              help="A readout time [ms] to test as a hypothesis (repeatable).")
@click.option("--window-s", type=click.FloatRange(min=0.0), default=3.0, show_default=True,
              help="Fit windows of this many seconds, one after the other, each reported as it ends, and their "
                   "spread (0: one fit over the whole clip, slow on long clips: 60 s took 47 min). A clip up to "
                   "1.5 windows is one window.")
@click.option("--camchain", default=None, type=click.Path(exists=True, dir_okay=False),
              help="Kalibr camchain whose T_cam_imu (or T_imu_cam) gives the known camera-IMU rotation (the gyro "
                   "is the IMU): the start of the fit instead of the 24 axis permutations.")
@click.option("--camera", default=None, help="The camchain's entry (name or rostopic); default: its only one.")
@click.option("--hold-rotation", is_flag=True, help="Hold the --camchain rotation fixed instead of fitting it.")
@click.option("--no-progress", is_flag=True, help="No progress lines (on stderr).")
def readout(clip, fmt, out_dir, intrinsics, readout_axis, mask_path, max_features, readout_ms, window_s, camchain,
            camera, hold_rotation, no_progress):
    """Measure a rolling-shutter readout from a gyro and a video, window by window; writes
    readout.json (a summary over the windows, each window's fit)."""
    import dataclasses
    import json
    from pathlib import Path

    from gtsam_rsvio.camera.models import PinholeCamera
    from gtsam_rsvio.datasets.phone import load_gyro_frames, load_mars_logger
    from gtsam_rsvio.diagnose.readout_windows import readout_windows_from_clip
    from gtsam_rsvio.errors import InputError
    from gtsam_rsvio.frontend import FrontendConfig

    if fmt == "gyro-frames":
        if intrinsics is None:
            raise InputError("gyro-frames stores no intrinsics: give --intrinsics FX FY CX CY", clip)
        c = load_gyro_frames(clip)
        h, w = c.frames[0].read().shape
        c.camera = PinholeCamera(*intrinsics, width=w, height=h)
    else:
        c = load_mars_logger(clip, *(intrinsics[2:] if intrinsics else (None, None)))
        if intrinsics:
            c.camera = dataclasses.replace(c.camera, fx=intrinsics[0], fy=intrinsics[1])
    lines = c.camera.height if readout_axis.endswith("v") else c.camera.width
    hyp = {f"{v:g} ms": v * 1e-3 / lines for v in readout_ms}
    R_G_C = None
    if camchain is not None:
        from gtsam_rsvio.datasets.euroc import read_kalibr_camchain
        from gtsam_rsvio.datasets.kalibr import select_camera

        entry = read_kalibr_camchain(camchain, select_camera(camchain, camera), required=True)
        if "T_B_C" not in entry:
            raise InputError("the camchain entry has no T_cam_imu or T_imu_cam", camchain)
        R_G_C = entry["T_B_C"][:3, :3]            # camera -> IMU = camera -> gyro
    if hold_rotation and R_G_C is None:
        raise click.UsageError("--hold-rotation needs --camchain (the known camera-IMU rotation)")
    say = None if no_progress else (lambda m: click.echo(m, err=True))
    span_s = (c.frames[-1].t_ns - c.frames[0].t_ns) * 1e-9 if c.frames else 0.0
    if window_s == 0 and span_s > 10.0:
        click.echo(f"warning: one fit over {span_s:.0f} s (--window-s 0) is slow (60 s took 47 min)", err=True)
    res, obs = readout_windows_from_clip(c, FrontendConfig(max_features=max_features, mask_path=mask_path), window_s,
                                         readout_axis=readout_axis, R_G_C=R_G_C, hold_rotation=hold_rotation,
                                         hypotheses=hyp, progress=say)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = res.as_dict()
    if len(res.windows) == 1 and res.windows[0].fit is not None:
        d.update(res.windows[0].fit.as_dict())       # one window: its fit at the top level, as before
    d.update(clip=str(clip), format=fmt, frames=len(obs), readout_axis=readout_axis, camera=dataclasses.asdict(c.camera))
    (out / "readout.json").write_text(json.dumps(d, indent=1))
    s = res.summary()
    for a in s["set_aside"]:
        click.echo(f"window at {a['t_start_s']:.1f} s set aside (not a result): {'; '.join(a['flags'])}")
    if s["kept_windows"] == 0:
        why = (f"{s['measurable_windows']} measurable window(s) set aside as implausible" if s["measurable_windows"]
               else f"none of {s['windows']} window(s) rotated enough (sensitivity below "
                    f"{res.settings['min_sensitivity_px_per_ms']} px/ms) or fitted")
        click.echo(f"readout not measured: {why}")
    else:
        spread = "" if s["readout_spread_std_s"] is None else f", spread {s['readout_spread_std_s'] * 1e3:.2f} ms (std)"
        se = "" if s["readout_mean_se_s"] is None else f" +- {s['readout_mean_se_s'] * 1e3:.2f}"
        formal = ("" if s["readout_mean_formal_se_s"] is None or s["readout_mean_se_s"] == s["readout_mean_formal_se_s"]
                  else f" (formal {s['readout_mean_formal_se_s'] * 1e3:.2f})")
        click.echo(f"readout {s['readout_median_s'] * 1e3:.2f} ms (median of {s['kept_windows']} of "
                   f"{s['windows']} windows; weighted mean {s['readout_mean_s'] * 1e3:.2f}{se} ms{formal}{spread}), "
                   f"offset {s['time_offset_median_s'] * 1e3:.2f} ms; {s['spread_note']}")
    for w in res.windows:
        for name, h in (w.fit.hypotheses.items() if w.fit is not None else ()):
            click.echo(f"  {w.t_start_s:.1f} s: {name}: readout {h['readout_s'] * 1e3:.2f} ms, cost {h['cost']:.1f} "
                       f"vs {w.fit.cost:.1f}")
    click.echo(f"written {out / 'readout.json'}")
