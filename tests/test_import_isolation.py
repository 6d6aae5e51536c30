"""Importing the packages and the loopback path never imports pyserial or python-can.

Drivers import their library only inside ``open()``; a service on the loopback driver, and every
test of the controller and the daemon, must work on a machine without either library.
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
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("serial", "can"))))
"""


def test_loopback_path_imports_neither_serial_nor_can():
    out = subprocess.run([sys.executable, "-c", PROBE.format(modules=MODULES)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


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
