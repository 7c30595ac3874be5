"""examples/isam2_rs_pipeline.py, a user's own iSAM2 pipeline with our factors (issue 15 item 3),
run on a short simulated sequence: it exits 0 only when the line delay, started at 0, ends
within 1 us of the truth (the issue's criterion), and prints PASS.
"""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "isam2_rs_pipeline.py"


@pytest.mark.slow
def test_isam2_example_recovers_the_line_delay():
    out = subprocess.run([sys.executable, str(EXAMPLE), "--profile", "fast-1", "--duration", "4"],
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "PASS" in out.stdout
