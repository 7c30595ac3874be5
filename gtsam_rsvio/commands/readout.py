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
def readout(clip, fmt, out_dir, intrinsics, readout_axis, mask_path, max_features, readout_ms):
    """Measure a rolling-shutter readout from a gyro and a video; writes readout.json."""
    import dataclasses
    import json
    from pathlib import Path

    from gtsam_rsvio.camera.models import PinholeCamera
    from gtsam_rsvio.datasets.phone import load_gyro_frames, load_mars_logger
    from gtsam_rsvio.diagnose.gyro_readout import readout_from_clip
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
    fit, obs = readout_from_clip(c, FrontendConfig(max_features=max_features, mask_path=mask_path),
                                 readout_axis=readout_axis, hypotheses=hyp)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = fit.as_dict()
    d.update(clip=str(clip), format=fmt, frames=len(obs), readout_axis=readout_axis, camera=dataclasses.asdict(c.camera))
    (out / "readout.json").write_text(json.dumps(d, indent=1))
    click.echo(f"readout {fit.readout_s * 1e3:.2f} +- {fit.line_delay_se_s * lines * 1e3:.2f} ms "
               f"(line delay {fit.line_delay_s * 1e6:.2f} us), offset {fit.time_offset_s * 1e3:.2f} ms, "
               f"{fit.n_pairs} pairs, median residual {fit.median_residual_px:.3f} px, "
               f"sensitivity {fit.rs_px_per_ms:.2f} px/ms")
    for name, h in fit.hypotheses.items():
        click.echo(f"  {name}: readout {h['readout_s'] * 1e3:.2f} ms, cost {h['cost']:.1f} vs {fit.cost:.1f}")
    click.echo(f"written {out / 'readout.json'}")
