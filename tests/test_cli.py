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


def test_package_errors_become_one_line_and_exit_1(tmp_path):
    # an output path that is a file cannot become a folder
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = CliRunner().invoke(main, ["demo", "--out", str(blocker / "sub")])
    assert r.exit_code == 1
    assert r.output.strip().startswith("gtsam-rsvio: error:") and "cannot create" in r.output
    assert len(r.output.strip().splitlines()) == 1 and r.exc_info[0] is SystemExit
