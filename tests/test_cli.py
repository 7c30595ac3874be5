import json

from click.testing import CliRunner

from gtsam_rsvio import __version__
from gtsam_rsvio.cli import main


def test_version_and_help():
    r = CliRunner().invoke(main, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0 and "demo" in r.output


def test_demo_runs_the_estimator_on_a_simulated_sequence(tmp_path):
    r = CliRunner().invoke(main, ["demo", "--out", str(tmp_path), "--duration", "5"])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    ape = json.loads((tmp_path / "ape.json").read_text())
    assert summary["keyframes"] > 10 and summary["error"] is None
    # medium-1 with truth-level sensors: the estimator measured 2.8 mm over 6 s; 3 cm is the
    # issue's bar for 60 s, a loose bound for this short run
    assert ape["rmse_m"] < 0.03
    # line delay from 0 converges near 29.47 us (measured 29.9 us after 6 s); 3 us is loose
    assert abs(summary["line_delay_final_s"] - 29.47e-6) < 3e-6


def test_package_errors_become_one_line_and_exit_1(tmp_path):
    # an output path that is a file cannot become a folder
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = CliRunner().invoke(main, ["demo", "--out", str(blocker / "sub")])
    assert r.exit_code == 1
    assert r.output.strip().startswith("gtsam-rsvio: error:") and "cannot create" in r.output
    assert len(r.output.strip().splitlines()) == 1 and r.exc_info[0] is SystemExit
