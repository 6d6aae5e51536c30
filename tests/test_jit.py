"""The compiled kernels (controller/jit.py): they compute exactly what their Python source says,
they are compiled at import and never inside a control cycle, and they work without a writable
cache."""
from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
from numba.core import caching

from controller import plant_model as pm
from controller.dhp import _internal_loop
from controller.jit import kernel

ROOT = Path(__file__).resolve().parents[1]

#: Plant steps and DHP steps (learning from zero weights), printed as JSON.
PROBE = """
import json, numpy as np
from controller import plant_model as pm
from controller.base import Reference
from controller.dhp import DHPConfig, DHPController
p = pm.nominal_params()
rng = np.random.default_rng(7)
q, qd = np.array([0.1, 0.4, -0.9]), np.array([0.2, -0.1, 0.3])
plant, u = [], []
for k in range(30):
    q, qd = pm.rk4_step(p, q, qd, rng.uniform(-0.5, 0.5, 3), 0.01)
    plant.append(q.tolist() + qd.tolist() + list(pm.accel(p, q, qd, (0.1, 0.2, 0.3))))
ctrl = DHPController(DHPConfig(), p, 3)
ref = Reference(np.array([0.1, 0.45, -0.85]), np.array([0.05, 0.0, -0.1]), np.zeros(3))
for k in range(30):
    out = ctrl.step(q + rng.normal(0, 0.01, 3), qd + rng.normal(0, 0.05, 3), ref, 0.01)
    u.append(out.u.tolist() + out.actor_error.tolist() + out.critic_error.tolist() + [out.iterations])
print(json.dumps({"plant": plant, "dhp": u, "weights": ctrl.weight_trace().tolist()}))
"""


def run_probe(**env: str) -> dict[str, list[float]]:
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **env})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_compiled_kernels_equal_their_python_source_to_the_bit() -> None:
    """NUMBA_DISABLE_JIT=1 runs the kernels as the plain Python they are written in: one source."""
    compiled, interpreted = run_probe(), run_probe(NUMBA_DISABLE_JIT="1")
    for key in compiled:
        assert np.array_equal(np.array(compiled[key]), np.array(interpreted[key])), key


def test_kernels_are_compiled_at_import_and_never_again() -> None:
    """Explicit signatures: a call with other types is refused instead of compiled on the spot (a
    compile inside a control cycle would be a multi-second overrun)."""
    for dispatcher in (pm._rk4_run, pm._accel, pm._inverse_mass_bias, _internal_loop):
        assert dispatcher.signatures, dispatcher
    counts = np.zeros(6, dtype=np.int64)
    with pytest.raises(TypeError, match="No matching definition"):
        pm._rk4_run(pm.nominal_params().coefficient_array, counts, np.zeros(3), np.zeros(3), 0.001, 1,
                    np.zeros(3), np.zeros(3), np.zeros(12))
    assert len(pm._rk4_run.signatures) == 1


FIRST_CALL_PROBE = """
import json, statistics, time
import numpy as np
from controller import plant_model as pm
from controller.base import Reference
from controller.factory import ControllersConfig, make_controller
model = pm.nominal_params()
q = np.array([0.0, 0.4, -0.9])
ratios = {}
for name in ("pd", "mnn", "dhp"):
    ctrl = make_controller(name, ControllersConfig(), model, 0)
    times = []
    for k in range(51):
        t = time.perf_counter(); ctrl.step(q + 1e-4 * k, np.zeros(3), Reference.hold(q), 0.01)
        times.append(time.perf_counter() - t)
    ratios[name] = times[0] / statistics.median(times[1:])
x, u = np.zeros(6), np.zeros(3)
times = []
for k in range(51):
    t = time.perf_counter(); pm.rk4_run(model, x, u, 1e-3, 10); times.append(time.perf_counter() - t)
ratios["plant"] = times[0] / statistics.median(times[1:])
print(json.dumps(ratios))
"""


def test_the_first_step_after_import_costs_no_compiler_start_up() -> None:
    """numba sets up its runtime and each function's dispatch on the first call (~10 ms, then
    ~0.3 ms a function: 100 to 2000 times a later call).  The controller modules make those first
    calls at import, so a fresh process's first controller step and first plant step are within a
    small factor of the later ones (cold caches only) and never a cycle overrun."""
    runs = []
    for _ in range(3):                   # three fresh processes: the median of each ratio
        proc = subprocess.run([sys.executable, "-c", FIRST_CALL_PROBE], cwd=ROOT, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    ratios = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
    assert max(ratios.values()) < 30, runs


def test_the_python_side_checks_the_shapes_the_kernels_trust() -> None:
    """numba does not check bounds: a wrong-sized array must be refused before the kernel runs."""
    from controller.dhp import SupervisoryConfig, supervisory_term
    p = pm.nominal_params()
    with pytest.raises(ValueError, match="shape"):
        pm.rk4_run(p, np.zeros(3), np.zeros(3), 1e-3, 1)
    with pytest.raises(ValueError, match="shape"):
        pm.rk4_run(p, np.zeros(6), np.zeros(2), 1e-3, 1)
    with pytest.raises(ValueError, match="shape"):
        pm.rk4_run(p, np.zeros(6), np.zeros(3), 1e-3, 1, lo=np.zeros(1))
    with pytest.raises(TypeError):
        pm.rk4_run(p, np.zeros(6, dtype=np.float32), np.zeros(3), 1e-3, 1)
    with pytest.raises(ValueError, match="three joints"):
        supervisory_term(SupervisoryConfig(), (0.1, 0.2))


def test_kernels_keep_the_gil() -> None:
    """A cycle that released the GIL inside a microsecond kernel would wait for it back (up to the
    switch interval) while the socket server holds it: the kernels are compiled without nogil."""
    from controller.mnn import _mnn_step
    from controller.pd import law_terms
    for dispatcher in (pm._rk4_run, pm._accel, _internal_loop, law_terms, _mnn_step):
        assert not dispatcher.targetoptions.get("nogil", False), dispatcher


def test_a_kernel_compiles_without_any_writable_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """No cache location (a read-only install without NUMBA_CACHE_DIR): numba refuses to cache,
    and the kernel is compiled in memory instead of failing the import."""
    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])
    with pytest.raises(RuntimeError, match="cannot cache"):
        numba.njit("float64(float64)", cache=True)(lambda x: 2.0 * x)

    @kernel("float64(float64)")
    def twice(x: float) -> float:
        return 2.0 * x

    assert twice(1.5) == 3.0


CACHE_PROBE = """
import json, numpy as np
import controller.jit as jit
from controller import plant_model as pm
from controller.base import Reference
from controller.pd import PDConfig, PDController
q = np.array([0.1, 0.5, -0.8])
out = PDController(PDConfig(), pm.nominal_params()).step(q, np.zeros(3), Reference.hold(q + 0.01), 0.01)
print(json.dumps({"u": out.u.tolist(), "cache": str(jit.CACHE_DIR)}))
"""


def test_a_changed_kernel_module_is_never_run_from_a_stale_cache(tmp_path: Path) -> None:
    """numba validates a cached kernel by its own file only; PD's law_terms calls the plant model's
    kernel.  Editing plant_model.py alone must still change what PD computes (the cache directory
    is named after every kernel source)."""
    tree = tmp_path / "tree"
    for package in ("controller", "config"):
        shutil.copytree(ROOT / package, tree / package, ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def probe(**extra: str) -> dict:
        proc = subprocess.run([sys.executable, "-c", CACHE_PROBE], cwd=tree, capture_output=True, text=True,
                              timeout=300, env={**env, **extra})
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    before = probe()
    assert probe() == before                              # the second start loads the cache
    source = tree / "controller" / "plant_model.py"
    text = source.read_text()
    assert "m11 = c[_C_I1] + " in text
    source.write_text(text.replace("m11 = c[_C_I1] + ", "m11 = 2.0 * c[_C_I1] + ", 1))
    after = probe()
    assert after["cache"] != before["cache"] and after["u"] != before["u"]
    assert after["u"] == probe(NUMBA_DISABLE_JIT="1")["u"]   # what the edited source says


def test_every_module_with_kernels_names_the_cache() -> None:
    """A kernel module left out of KERNEL_SOURCES could be run stale after an edit."""
    from controller import jit
    with_kernels = sorted(p.name for p in (ROOT / "controller").glob("*.py") if "@kernel(" in p.read_text())
    assert set(with_kernels) <= set(jit.KERNEL_SOURCES), with_kernels


def test_wrong_sized_config_tuples_are_refused_before_any_kernel_reads_them() -> None:
    """Configs built in Python skip the loader's length checks; the kernels do not check bounds."""
    from controller.dhp import DHPConfig, DHPController, SupervisoryConfig, supervisory_term
    from controller.mnn import MNNConfig, MNNController
    from controller.pd import PDConfig, PDController, TrackingGains
    model = pm.nominal_params()
    with pytest.raises(ValueError, match="three joints"):
        PDController(PDConfig(gains=TrackingGains(lambda_=(1.0,))), model)          # type: ignore[arg-type]
    with pytest.raises(ValueError, match="three joints"):
        DHPController(DHPConfig(gains=TrackingGains(k_d=(1.2, 1.2))), model, 0)     # type: ignore[arg-type]
    with pytest.raises(ValueError, match="supervisory.b"):
        DHPController(DHPConfig(supervisory=SupervisoryConfig(b=(0.1,))), model, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="supervisory.b"):
        supervisory_term(SupervisoryConfig(b=(0.1,)), (0.0, 0.0, 0.0))              # type: ignore[arg-type]
    with pytest.raises(ValueError, match="input_scale"):
        MNNController(MNNConfig(input_scale=(1.0, 1.0)), model, 0)                  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="at least one step"):
        pm.rk4_run(model, np.zeros(6), np.zeros(3), 1e-3, 0)
