"""The README's measured table and the files under results/ are well-formed (no benchmark is run).

Every row of the table between the markers names a generator that ``benchmarks/results.py --list``
knows and the commit its figure came from; the table is the one ``results.py`` builds from the
files under ``results/`` (so no figure was typed by hand); every ``results/*.md`` but the folder's
README carries a stamp header (commit, load at start and end, machine) matching its ``.json``.
"""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def results():
    spec = importlib.util.spec_from_file_location("benchmarks_results", ROOT / "benchmarks" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod          # dataclasses look their module up while the file runs
    spec.loader.exec_module(mod)
    return mod


def measured_block() -> str:
    text = (ROOT / "README.md").read_text()
    assert text.count("<!-- measured:begin -->") == 1 and text.count("<!-- measured:end -->") == 1
    return text.split("<!-- measured:begin -->", 1)[1].split("<!-- measured:end -->", 1)[0].strip()


def table_rows(block: str) -> list[list[str]]:
    lines = block.splitlines()
    assert lines[0] == "| what | figure | command | at commit |" and lines[1] == "|---|---|---|---|"
    rows = []
    for line in lines[2:]:
        assert line.startswith("| ") and line.endswith(" |"), line
        rows.append([c.strip() for c in line[2:-2].split(" | ")])
    return rows


def test_every_row_names_a_listed_command_and_a_commit():
    listed = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "results.py"), "--list"], capture_output=True,
                            text=True, check=True, cwd=ROOT).stdout
    names = {line.split()[0] for line in listed.splitlines()[1:] if line and not line.startswith("minutes:")}
    assert len(names) >= 10, listed
    rows = table_rows(measured_block())
    seen = []
    for what, figure, command, commit in rows:
        m = re.search(r"`python benchmarks/results\.py --only (\w+)`", command)
        assert m and m.group(1) in names, command
        seen.append(m.group(1))
        assert re.search(r"\b[0-9a-f]{7}(-dirty)?\b", commit) or commit == "never measured", commit
        if figure == "not regenerated at this commit":
            assert commit.startswith(("last measured at ", "never measured")), commit
        else:
            assert re.fullmatch(r"[0-9a-f]{7}(-dirty)? \(load [0-9.]+(-[0-9.]+)?\)", commit), commit
    assert sorted(seen) == sorted(names)        # one row per generator


def test_table_is_built_from_the_results_files(results):
    assert measured_block() == results.readme_table()


def test_results_files_carry_a_stamp(results):
    mds = [p for p in sorted((ROOT / "results").glob("*.md")) if p.name != "README.md"]
    for md in mds:
        stamp = results.read_stamp(md)
        assert stamp is not None, f"{md.name}: no stamp on its first line"
        assert re.fullmatch(r"[0-9a-f]{7}", stamp["commit"]) and isinstance(stamp["dirty"], bool), md.name
        assert len(stamp["load_start"]) == 3 and len(stamp["load_end"]) == 3, md.name
        assert stamp["machine"]["cores"] >= 1 and stamp["machine"]["gtsam"], md.name
        assert f"at commit {stamp['commit']}" in md.read_text().splitlines()[3], md.name
        twin = md.with_suffix(".json")
        if md.stem in results.BY_NAME:
            assert json.loads(twin.read_text())["stamp"] == stamp, md.name
    for js in (ROOT / "results").glob("*.json"):
        d = json.loads(js.read_text())
        stamp = d.get("stamp") or d.get("meta", {}).get("stamp")
        assert stamp and re.fullmatch(r"[0-9a-f]{7}", stamp["commit"]), js.name


def test_stamp_round_trip(results, tmp_path):
    stamp = dict(results.start_stamp("spline"), load_end=[0.1, 0.2, 0.3], wall_s=1.0, command="x")
    md = tmp_path / "spline.md"
    md.write_text(results.stamp_header(stamp, results.BY_NAME["spline"]) + "\nbody\n")
    assert results.read_stamp(md) == stamp
    (tmp_path / "other.md").write_text("# hand-written\n")
    assert results.read_stamp(tmp_path / "other.md") is None
