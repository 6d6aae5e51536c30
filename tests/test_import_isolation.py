"""Importing the packages and the loopback path never imports pyserial or python-can, nor the
research extra's libraries (dask, distributed, pyarrow, mcap) or matplotlib.

Drivers import their library only inside ``open()``; a service on the loopback driver, and every
test of the controller and the daemon, must work on a machine without either library.  scorbotd
must not load the research tools' libraries either (start-up time, memory, and a daemon that
works without the extra): ``research/`` and ``daemon/report.py`` import them inside functions.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MODULES = ["controller", "daemon", "drivers", "drivers.registry", "drivers.loopback", "drivers.sim_arm",
           "drivers.base", "config"]

PROBE = """
import importlib, json, pkgutil, sys
for name in {modules!r}:
    importlib.import_module(name)
for package in ("controller", "daemon"):  # every module of the two layers, not only the packages
    for info in pkgutil.iter_modules(importlib.import_module(package).__path__, package + "."):
        importlib.import_module(info.name)
from drivers.registry import create_driver
from controller.arm import ArmConfig
d = create_driver("loopback", ArmConfig())
with d:
    d.read()
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {tops!r})))
"""
#: Top-level packages of the research extra and the plot extra.
RESEARCH_LIBS = ("dask", "distributed", "pyarrow", "mcap", "matplotlib")
#: Every module of research/: they too import those libraries only where they are used.
RESEARCH_MODULES = ["research", "research.compare", "research.sweep", "research.sweep_spec", "research.export",
                    "research.sweep_figures"]


def test_loopback_path_imports_neither_serial_nor_can():
    out = subprocess.run([sys.executable, "-c", PROBE.format(modules=MODULES, tops=("serial", "can"))], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_daemon_and_the_research_modules_import_no_dask_mcap_pyarrow_or_matplotlib():
    """scorbotd's whole import graph (every controller and daemon module, the service, the CLI) and
    the research modules themselves: none of the extra's libraries until a command uses them."""
    modules = [*MODULES, "daemon.service", "daemon.cli", *RESEARCH_MODULES]
    out = subprocess.run([sys.executable, "-c", PROBE.format(modules=modules, tops=RESEARCH_LIBS)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_research_probe_would_see_dask_and_mcap():
    probe = ("import json, sys, research.sweep, research.export; import distributed, mcap.writer; "
             f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({list(RESEARCH_LIBS)!r}))))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert {"dask", "distributed", "mcap"} <= set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_the_probe_would_see_an_import():
    """The check itself works: importing the library shows up in sys.modules."""
    probe = "import json, sys, serial; print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'serial')))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "serial" in json.loads(out.stdout)


def test_scorbotctl_starts_without_the_numerical_layers():
    """`scorbotctl estop` must be quick: its start imports neither numpy nor PyYAML nor the
    controllers (bench/cli_startup.py measures what that saves)."""
    probe = ("import json, sys, daemon.cli\n"
             "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
             "('numpy', 'yaml', 'structlog', 'numba', 'controller', 'drivers'))))\n")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
