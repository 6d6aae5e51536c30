"""The firmware's build for the tests: ``make -C firmware`` once per session, or one skip reason.

Every firmware test calls :func:`require_firmware` (directly or through a rig), so on a machine
without the AVR toolchain or simavr they all skip from this one place with this one reason
(pytest's ``-ra`` summary folds them into a single line), and nothing else skips.
"""
from __future__ import annotations

import functools
import shutil
import subprocess
from pathlib import Path

import pytest

from drivers.emulators.firmware_box import BUILD_DIR, FIRMWARE_DIR

#: The Debian packages that the firmware tests need.
PACKAGES = "gcc-avr avr-libc simavr libsimavr-dev libelf-dev"
_TOOLS = ("avr-gcc", "avr-objcopy", "avr-objdump", "avr-size", "gcc", "make")
_FILES = ("/usr/include/simavr/sim_avr.h", "/usr/include/simavr/parts/uart_pty.h",
          "/usr/lib/avr/include/avr/io.h", "/usr/include/libelf.h")

ELF = BUILD_DIR / "scorbot-box.elf"
WRAP_ELF = BUILD_DIR / "scorbot-box-wrap.elf"
HOME_HIGH_ELF = BUILD_DIR / "scorbot-box-home-high.elf"
WIRE_TOOL = BUILD_DIR / "wire_tool"
HARNESS = BUILD_DIR / "cosim"


def missing_toolchain() -> list[str]:
    """The tools and headers that are not installed (empty: everything is there)."""
    missing = [t for t in _TOOLS if shutil.which(t) is None]
    missing += [f for f in _FILES if not Path(f).exists()]
    return missing


@functools.lru_cache(maxsize=1)
def _build() -> str | None:
    """Runs make once; returns the skip reason, or None when built."""
    missing = missing_toolchain()
    if missing:
        return f"firmware tests need the AVR toolchain and simavr: apt-get install {PACKAGES}"
    proc = subprocess.run(["make", "-C", str(FIRMWARE_DIR), "all"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"`make -C {FIRMWARE_DIR} all` failed:\n{proc.stdout}\n{proc.stderr}")
    return None


def require_firmware() -> None:
    """Build the firmware and the harness (once), or skip the calling test."""
    reason = _build()
    if reason is not None:
        pytest.skip(reason)
