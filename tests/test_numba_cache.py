"""Compiled numba kernels are cached in a user cache directory, never inside the installed
package (issue 14: leftover ``site-packages/gtsam_rsvio/*/__pycache__/*.nbi`` made a namespace
package that broke ``import gtsam_rsvio`` after the README's second install). Each case runs in a
fresh interpreter, because numba reads ``NUMBA_CACHE_DIR`` once per process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import gtsam_rsvio

PACKAGE = Path(gtsam_rsvio.__file__).parent

# compiles and caches one small kernel (so3.expmap), then reports where numba put it
_PROBE = """
import json, sys
{pre}
import gtsam_rsvio
import numpy as np
from gtsam_rsvio.trajectory import so3
so3.expmap(np.zeros(3), np.empty((3, 3)))
import numba.core.config as config
print(json.dumps({{"config": config.CACHE_DIR, "locator": so3.expmap._cache._cache_path}}))
"""


def _probe(tmp_path, env_extra, pre=""):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", _PROBE.format(pre=pre)], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _index_files(root: Path) -> list[Path]:
    return sorted(root.rglob("so3.expmap-*.nbi"))


def test_kernels_are_cached_under_xdg_cache_home_not_in_the_package(tmp_path):
    in_package_before = {p: p.stat().st_mtime_ns for p in _index_files(PACKAGE)}
    got = _probe(tmp_path, {"XDG_CACHE_HOME": str(tmp_path / "xdg")})
    expected = tmp_path / "xdg" / "gtsam_rsvio" / "numba"
    assert got["config"] == str(expected) and Path(got["locator"]).is_relative_to(expected)
    assert _index_files(expected), "the kernel's index was not written to the user cache"
    # nothing new or rewritten beside the sources (a checkout may hold files of older runs)
    assert {p: p.stat().st_mtime_ns for p in _index_files(PACKAGE)} == in_package_before


def test_a_users_own_numba_cache_dir_is_kept(tmp_path):
    got = _probe(tmp_path, {"NUMBA_CACHE_DIR": str(tmp_path / "mine"), "XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert got["config"] == str(tmp_path / "mine") and _index_files(tmp_path / "mine")
    assert not (tmp_path / "xdg").exists()


def test_numba_imported_before_the_package_still_caches_in_the_user_directory(tmp_path):
    got = _probe(tmp_path, {"XDG_CACHE_HOME": str(tmp_path / "xdg")}, pre="import numba")
    assert Path(got["locator"]).is_relative_to(tmp_path / "xdg" / "gtsam_rsvio" / "numba")


def test_an_unwritable_default_falls_back_to_a_temporary_folder_not_the_package(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")                       # XDG_CACHE_HOME below a file: cannot be created
    got = _probe(tmp_path, {"XDG_CACHE_HOME": str(blocker)})
    import tempfile

    expected = Path(tempfile.gettempdir()) / f"gtsam_rsvio-numba-{os.getuid()}"
    assert got["config"] == str(expected) and Path(got["locator"]).is_relative_to(expected)
