"""The factor toolkit's end-to-end example (slow: run with ``pytest -m slow``).

``examples/batch_rs_calibration.py`` exits 0 only when the batch LM recovers the line delay
within 1 us and the trajectory within 2 cm RMS (issue 4's criteria) on a simulated fast
sequence; here on a 4 s fast-2 run to keep it near a minute.
"""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "batch_rs_calibration.py"


@pytest.mark.slow
def test_batch_example_recovers_line_delay_and_trajectory():
    out = subprocess.run([sys.executable, str(EXAMPLE), "--profile", "fast-2", "--duration", "4",
                          "--seed", "3"], capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "PASS" in out.stdout
