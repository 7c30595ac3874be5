"""The README's section "The factors in your own graph" runs verbatim (issue 15).

The python block is taken from README.md as it stands and executed; it must finish and recover
the line delay from 0: measured 29.56 us/row against 29.47 (the snippet's 1 s of fast-1 motion,
0.5 px noise); 0.5 us is the bound, 5x the measured error and half the issue's 1 us criterion.
"""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def snippet() -> str:
    text = README.read_text()
    section = text.split("## The factors in your own graph", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, f"expected one python block in the section, found {len(blocks)}"
    return blocks[0]


def test_readme_section_runs_and_recovers_the_line_delay(capsys):
    ns: dict = {"__name__": "readme_snippet"}
    exec(compile(snippet(), "README.md (The factors in your own graph)", "exec"), ns)
    out = capsys.readouterr().out
    assert "line delay" in out
    td = ns["keys"].line_delay_s(ns["result"])
    assert abs(td - ns["sim"].line_delay_true_s) < 0.5e-6, out
