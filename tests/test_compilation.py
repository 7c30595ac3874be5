"""First-run compilation (issue 14): one specialization per spline kernel, compilation announced
and timed, and the real-time factor without it.

Measured with a cold cache on this 2-core machine (4 s demo, CPU seconds of compilation, which
load on the machine inflates less than wall time): 50.8 s before (evaluate compiled in three
specializations: a non-contiguous np.stack of gtsam's column-major matrices, and a literal
``False`` passed from compiled callers; np.linalg.det/solve in the triangulation), 23.2 s after.
"""

import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import gtsam
import numpy as np
import pytest
from numba import njit

from gtsam_rsvio.compilation import CompileWatch, realtime_text, watch_compilation
from gtsam_rsvio.estimator.landmarks import _solve3
from gtsam_rsvio.keys import pos_key, rot_key
from gtsam_rsvio.trajectory import kernels


def _segment_values():
    v = gtsam.Values()
    for k in range(4):
        v.insert(rot_key(k), gtsam.Rot3.Rx(0.1 * k).compose(gtsam.Rot3.Rz(0.05 * k)))
        v.insert(pos_key(k), np.array([0.1 * k, 0.0, -0.2 * k]))
    return v, [rot_key(k) for k in range(4)], [pos_key(k) for k in range(4)]


def test_control_points_from_values_are_c_contiguous():
    """The cause of a second specialization: a np.stack of gtsam's (column-major) matrices has
    strides (72, 8, 24), neither C nor F, so numba typed it 'A'."""
    v, rk, pk = _segment_values()
    stacked = np.stack([v.atRot3(k).matrix() for k in rk])
    assert not stacked.flags.c_contiguous
    R4, p4 = kernels.segment_from_values(v, rk, pk)
    assert R4.flags.c_contiguous and p4.flags.c_contiguous and R4.dtype == p4.dtype == np.float64
    np.testing.assert_array_equal(R4, stacked)


_PROBE = """
import numpy as np, gtsam
from gtsam_rsvio.keys import pos_key, rot_key
from gtsam_rsvio.trajectory import kernels, kernels_nonuniform as kn
from gtsam_rsvio.trajectory.spline import SplineLayout
from gtsam_rsvio.factors import _imu_kernel as ik
v = gtsam.Values()
for k in range(4):
    v.insert(rot_key(k), gtsam.Rot3.Rx(0.1 * k)); v.insert(pos_key(k), np.array([0.1 * k, 0.0, 0.0]))
R4, p4 = kernels.segment_from_values(v, [rot_key(k) for k in range(4)], [pos_key(k) for k in range(4)])
_, u, Mc, dt = SplineLayout(0.05).basis_at([0.01, 0.035])
kn.evaluate_local(R4, p4, u, Mc, dt, True, False)                 # the gauge / fit path (Python)
b = gtsam.imuBias.ConstantBias()
ik.imu_segment(R4, p4, u, Mc, dt, np.zeros((2, 3)), np.zeros((2, 3)), b.accelerometer(), b.gyroscope(),
               np.array([0.0, 0.0, -9.81]), True)                  # compiled caller of evaluate_local
D, Q = kernels.pair_deltas(R4)
kn.evaluate(R4, p4, D, Q, np.zeros(2, dtype=np.int64), u, Mc, dt, True, False)   # the spline's path
"""


def _overloads(cache_dir: Path, stem: str) -> int:
    (index,) = cache_dir.rglob(f"{stem}-*.nbi")
    with open(index, "rb") as fh:
        pickle.load(fh)                       # numba's version stamp
        _stamp, overloads = pickle.loads(fh.read())
    return len(overloads)


def test_the_spline_kernels_compile_once_from_python_and_from_compiled_callers(tmp_path):
    """A cold cache (its own folder) and the three ways the estimator reaches the spline kernels:
    each kernel is compiled in one specialization (was: evaluate 3, evaluate_local 2, pair_deltas
    2). About 10 s of compilation."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    counts = {k: _overloads(tmp_path / "cache", f"{m}.{k}") for m, k in (
        ("kernels_nonuniform", "evaluate"), ("kernels_nonuniform", "evaluate_local"), ("kernels", "pair_deltas"))}
    assert counts == {"evaluate": 1, "evaluate_local": 1, "pair_deltas": 1}


def test_the_watch_announces_once_and_times_only_compilation():
    said = []

    def fresh(x):        # no cache=True: compiled on its first call in this process, every time
        return x * 2.0 + 1.0

    f = njit(fresh)
    with watch_compilation(announce=said.append) as watch:
        assert f(1.0) == 3.0
        assert f(2.0) == 5.0                   # compiled already: no event
        g = njit(lambda x: x - 1.0)
        assert g(1.0) == 0.0
    assert watch.compilations == 2 and len(said) == 1 and said[0].startswith("compiling kernels (first run only")
    assert 0.0 < watch.wall_s and 0.0 < watch.cpu_s
    assert watch.report() == f"compiled 2 kernels in {watch.wall_s:.1f} s (first run only)"
    assert CompileWatch().report() is None


def test_realtime_text_says_the_factor_excludes_compilation():
    s = {"wall_s": 30.0, "compile_s": 20.0, "data_s": 5.0, "realtime_factor": 5.0 / 10.0}
    assert realtime_text(s) == "30.0 s (0.50x real time without the 20.0 s of first-run compilation)"
    assert realtime_text({"wall_s": 10.0, "compile_s": 0.0, "realtime_factor": 0.5}) == "10.0 s (0.50x real time)"


def test_a_run_records_compile_seconds_and_a_factor_without_them(tmp_path):
    """A real run on a short simulated sequence: ``realtime_factor = data_s / (wall_s - compile_s)``
    (float identity, so 1e-12)."""
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    seq = simulate(SimConfig(profile="medium-1", duration_s=2.0, seed=1)).sequence
    s = run_sequence(seq, EstimatorConfig(), tmp_path)
    assert s["compile_s"] >= 0.0 and s["compile_s"] < s["wall_s"]
    assert s["realtime_factor"] == pytest.approx(s["data_s"] / (s["wall_s"] - s["compile_s"]), rel=1e-12)
    assert json.loads((tmp_path / "summary.json").read_text())["compile_s"] == s["compile_s"]


def test_solve3_matches_lapack():
    """Cramer's rule for the triangulation's 3x3 normal equations (replacing np.linalg.solve/det):
    random SPD systems, relative 1e-12 (measured 8e-15); a singular one returns det 0."""
    rng = np.random.default_rng(3)
    for _ in range(100):
        M = rng.normal(size=(3, 3))
        A = M @ M.T + 0.05 * np.eye(3)
        b = rng.normal(size=3)
        X = np.empty(3)
        det = _solve3(A, b, X)
        np.testing.assert_allclose(X, np.linalg.solve(A, b), rtol=1e-12, atol=1e-12 * np.abs(X).max())
        assert det == pytest.approx(np.linalg.det(A), rel=1e-12)
    assert _solve3(np.ones((3, 3)), np.ones(3), np.empty(3)) == 0.0


_WARM_THEN_RUN = """
import json, sys
from gtsam_rsvio.compilation import KERNELS, CompileWatch, cold_kernels, warm_kernels, watch_compilation
from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.simulate import simulate

cold_before = cold_kernels()
warm_watch = CompileWatch()
warm_s = warm_kernels(warm_watch, min_free_cores=None)   # however loaded the machine running the tests
cold_after = cold_kernels()
seq = simulate(SimConfig(profile="medium-1", duration_s=4.0, seed=2)).sequence
with watch_compilation() as watch:
    s = run_sequence(seq, EstimatorConfig(), sys.argv[1])
print(json.dumps({"cold_before": len(cold_before), "kernels": len(KERNELS), "cold_after": cold_after,
                  "warm_s": warm_s, "warm_count": warm_watch.compilations, "compiled_in_run": watch.compilations, "keyframes": s["keyframes"],
                  "line_delay": s["line_delay_final_s"]}))
"""


def test_the_warm_up_compiles_every_kernel_a_run_needs(tmp_path):
    """A cold cache (its own folder): :func:`warm_kernels` compiles ``KERNELS`` in two worker
    processes, and a 4 s estimation afterwards (window, visual batch, IMU factors, marginalization,
    triangulation all reached) compiles nothing. When a kernel's arguments change and ``KERNELS``
    is not updated, the run compiles that kernel itself and this test fails: update the argument
    types in ``gtsam_rsvio/compilation.py``. About 25 s of CPU on this machine."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", _WARM_THEN_RUN, str(tmp_path / "run")], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["cold_before"] == r["kernels"] and r["cold_after"] == [] and r["warm_s"] > 0.0
    assert r["warm_count"] == r["kernels"]      # the count the CLI prints: every kernel once
    assert r["keyframes"] > 5 and r["line_delay"] is not None      # the run reached the window
    assert r["compiled_in_run"] == 0, "a kernel compiled during the run: KERNELS is out of date"


def test_the_warm_up_gate_sees_a_busy_core_at_once():
    """The warm-up's gate measures idle cores now (/proc/stat over 0.25 s), not the 1-minute
    load average, which lagged a minute behind and skipped the warm-up of `.ci/run`'s first demo.
    One busy process takes a whole core: the idle count must drop by more than half a core
    within the first second (the load average moves by about 1 - exp(-1/60) = 0.017 of it)."""
    from gtsam_rsvio.compilation import _free_cores

    if not Path("/proc/stat").exists():
        pytest.skip("no /proc/stat: the gate falls back to the load average")
    cores = os.cpu_count() or 1
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        free = _free_cores()
    finally:
        busy.kill()
        busy.wait()
    assert 0.0 <= free < cores - 0.5


def test_the_warm_up_workers_import_this_package_wherever_they_start(tmp_path):
    """A worker started in a folder that holds another ``gtsam_rsvio`` (a source tree beside an
    installed copy, as `.ci/run`'s demo runs) must still import the package this process runs:
    numba caches a kernel under its source file's path, so kernels compiled for the other copy
    were no use, and the run compiled all of them again."""
    import gtsam_rsvio
    from gtsam_rsvio.compilation import _worker_command

    decoy = tmp_path / "gtsam_rsvio"
    decoy.mkdir()
    (decoy / "__init__.py").write_text("")
    cmd = _worker_command(0)
    probe = cmd[:2] + [cmd[2].split("from gtsam_rsvio.compilation")[0] + "import gtsam_rsvio; print(gtsam_rsvio.__file__)"]
    out = subprocess.run(probe, cwd=tmp_path, capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out).resolve() == Path(gtsam_rsvio.__file__).resolve()
    bare = subprocess.run([sys.executable, "-c", "import gtsam_rsvio; print(gtsam_rsvio.__file__)"], cwd=tmp_path,
                          capture_output=True, text=True, check=True).stdout.strip()
    assert Path(bare).resolve() == (decoy / "__init__.py").resolve()   # the decoy would have won
