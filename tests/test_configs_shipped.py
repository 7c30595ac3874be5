"""The named configs are package data (issue 14: after ``pip install .`` the old lookup pointed at
``site-packages/configs`` and ``--config sim_images`` failed): found by name from a source
checkout and from a built wheel, listed by ``run --help``; the top-level ``configs/`` of the
repository stays (the team's layout) as a link to the package's folder."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

from click.testing import CliRunner

import gtsam_rsvio
from gtsam_rsvio.cli import main
from gtsam_rsvio.configs import CONFIG_DIR, config_names, config_path
from gtsam_rsvio.datasets.config import load_config

REPO = Path(__file__).resolve().parents[1]
# the configs the README and the benchmarks name
SHIPPED = {"euroc", "sensetime", "sim", "sim_images", "tum_rsvi", "whu_rsvi"}


def test_configs_live_in_the_package_and_the_top_level_folder_links_to_them():
    assert CONFIG_DIR == Path(gtsam_rsvio.__file__).resolve().parent / "configs"
    assert SHIPPED <= set(config_names())
    assert config_path("sim_images") == CONFIG_DIR / "sim_images.yaml"
    top = REPO / "configs"
    assert top.is_symlink() and top.resolve() == CONFIG_DIR
    assert not Path(os.readlink(top)).is_absolute()            # a relative link survives a clone
    assert load_config("sim_images").frontend.as_dict() == load_config(top / "sim_images.yaml").frontend.as_dict()


def test_run_help_lists_the_shipped_names():
    r = CliRunner().invoke(main, ["run", "--help"])
    assert r.exit_code == 0
    flat = " ".join(r.output.split())
    assert f"({', '.join(config_names())})" in flat and "sim_images" in flat


_PROBE = """
import json, gtsam_rsvio
from gtsam_rsvio.datasets.config import load_config
from gtsam_rsvio.configs import config_names
cfg = load_config("sim_images")
print(json.dumps({"package": gtsam_rsvio.__file__, "config": cfg.path, "names": config_names()}))
"""


def test_a_wheel_holds_the_configs_and_finds_them_by_name(tmp_path):
    """Build the wheel, unpack it as a non-editable install would, load ``sim_images`` there."""
    # pip's isolated build (pyproject's setuptools>=68 + wheel, from pip's cache): about 6 s here
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path / "dist"),
                            str(REPO)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr
    wheel = next((tmp_path / "dist").glob("gtsam_rsvio-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert {f"gtsam_rsvio/configs/{n}.yaml" for n in SHIPPED} <= set(names)
    assert not any(n.startswith("configs/") for n in names)     # nothing at the top of site-packages
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(got["package"]).is_relative_to(site), got       # the unpacked wheel, not the checkout
    assert Path(got["config"]) == site / "gtsam_rsvio" / "configs" / "sim_images.yaml"
    assert SHIPPED <= set(got["names"])
