"""The encoder decoder keeps up with the arm, from the cycle counts of the compiled interrupt
handlers (firmware/tools/isr_cycles.py over the ELF that is flashed)."""
from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from drivers.emulators.firmware_box import FIRMWARE_DIR
from support.firmware import ELF

pytestmark = pytest.mark.firmware


def isr_report() -> dict:
    spec = importlib.util.spec_from_file_location("isr_cycles", FIRMWARE_DIR / "tools" / "isr_cycles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.report(str(ELF), "avr-objdump")


def test_the_encoder_handler_is_branch_free_and_keeps_up_with_margin():
    r = isr_report()
    assert r["encoder_isr_branch_free"], "its time would depend on the path"
    # no axis may change twice between two reads of the port, at 1.5 x the fastest edge rate
    assert r["encoder_worst_gap_between_reads_cycles"] * 1.5 < r["fastest_edge_interval_cycles"]
    assert r["margin_at_fastest_rate"] > 3.0      # docs/hardware-box.md states 3.6
    assert r["cpu_load_three_axes_at_fastest"] < 0.7


def test_every_handler_is_bounded_and_counted():
    r = isr_report()
    names = set(r["isr_worst_cycles"])
    assert {"PCINT0 (encoders)", "USART0_RX", "USART0_UDRE", "TIMER1_OVF (clock)",
            "TIMER3_COMPA (1 kHz tick)", "INT4 (e-stop wake-up)"} == names
    assert all(0 < c < 250 for c in r["isr_worst_cycles"].values())


def test_the_tool_refuses_a_loop_in_a_handler(tmp_path):
    """A handler with a backward branch has no bound: the tool must say so, not count it."""
    src = tmp_path / "loop.c"
    src.write_text("#include <avr/interrupt.h>\nvolatile unsigned char n;\n"
                   "ISR(INT0_vect) { while (n) n--; }\nint main(void) { for (;;) {} }\n")
    elf = tmp_path / "loop.elf"
    subprocess.run(["avr-gcc", "-mmcu=atmega2560", "-Os", "-o", str(elf), str(src)], check=True)
    proc = subprocess.run([sys.executable, str(FIRMWARE_DIR / "tools" / "isr_cycles.py"), str(elf)],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and "loop" in proc.stderr
