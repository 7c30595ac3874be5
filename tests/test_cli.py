import json

from click.testing import CliRunner

from gtsam_rsvio import __version__
from gtsam_rsvio.cli import main


def test_version_and_help():
    r = CliRunner().invoke(main, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0 and "demo" in r.output


def test_demo_writes_summary(tmp_path):
    r = CliRunner().invoke(main, ["demo", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    # the synthetic motion is smooth on the 0.05 s knot scale: a cubic spline fits it to well
    # below a millimetre / milliradian (measured ~1e-5 m and ~4e-6 rad)
    assert summary["pos_err_rms_m"] < 1e-3
    assert summary["rot_err_rms_rad"] < 1e-3
