#!/usr/bin/env python3
"""Worst-case cycle counts of the firmware's interrupt handlers, from the compiled ELF.

Reads ``avr-objdump -d`` of the ELF, takes every interrupt handler (``__vector_N``), builds its
control-flow graph from the branch and skip instructions, and finds the longest path from the
entry to a ``reti`` with the ATmega2560's instruction timings (AVR Instruction Set Manual, the
"#Clocks" column for devices with a 22-bit PC: call 5, rcall/icall 4, ret/reti 5, push/pop 2,
ld/st/lds/sts 2, lpm/elpm 3, branches 1 not taken / 2 taken, skips 1/2/3).  A loop in a handler
is an error (its time would be unbounded).  Then the encoder bound: the longest time between
two reads of the encoder port while edges keep coming (docs/hardware-box.md, "Encoder timing").

Prints JSON.  Usage: ``isr_cycles.py ELF [--objdump avr-objdump]``.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from functools import lru_cache

F_CPU_HZ = 16_000_000
#: Interrupt response on a 22-bit-PC AVR: 5 cycles to push the 3-byte PC and jump to the vector,
#: plus the vector table's JMP (3); an instruction in progress finishes first (at most 5 cycles).
RESPONSE_CYCLES = 5 + 3
LONGEST_INSTRUCTION_CYCLES = 5
#: Vector numbers on the ATmega2560 (datasheet table 14-1, counted from RESET = 0).
VECTOR_NAMES = {5: "INT4 (e-stop wake-up)", 9: "PCINT0 (encoders)", 20: "TIMER1_OVF (clock)",
                25: "USART0_RX", 26: "USART0_UDRE", 32: "TIMER3_COMPA (1 kHz tick)"}
ENCODER_VECTOR = 9
#: Motor and encoder figures (shared/design/scorbot-hardware.md 1-2): no-load 5900 rpm at 12.5 V,
#: 80 counts per motor revolution at x4; the box can put the full 24 V on a motor.
NO_LOAD_RPM_AT_12V5 = 5900.0
SUPPLY_V = 24.0
COUNTS_PER_MOTOR_REV = 80

FIXED = {
    "push": 2, "pop": 2, "ld": 2, "ldd": 2, "st": 2, "std": 2, "lds": 2, "sts": 2,
    "lpm": 3, "elpm": 3, "spm": 4, "mul": 2, "muls": 2, "mulsu": 2, "fmul": 2, "fmuls": 2,
    "fmulsu": 2, "adiw": 2, "sbiw": 2, "sbi": 2, "cbi": 2, "rjmp": 2, "jmp": 3, "ijmp": 2,
    "eijmp": 2, "rcall": 4, "call": 5, "icall": 4, "eicall": 4, "ret": 5, "reti": 5,
}
SKIPS = {"sbrc", "sbrs", "sbic", "sbis", "cpse"}
LINE = re.compile(r"^\s*([0-9a-f]+):\s+((?:[0-9a-f]{2} )+)\s*(\S+)\s*([^;]*)")


def disassemble(elf: str, objdump: str) -> dict[str, list[tuple[int, int, str, str]]]:
    """Handler name -> [(address, size in bytes, mnemonic, operands)]."""
    text = subprocess.run([objdump, "-d", elf], check=True, capture_output=True, text=True).stdout
    handlers: dict[str, list] = {}
    current = None
    for line in text.splitlines():
        head = re.match(r"^[0-9a-f]+ <(\w+)>:", line)
        if head:
            current = head.group(1) if head.group(1).startswith("__vector_") else None
            if current:
                handlers[current] = []
            continue
        m = LINE.match(line)
        if current and m:
            handlers[current].append((int(m.group(1), 16), len(m.group(2).split()), m.group(3),
                                      m.group(4).strip()))
    return handlers


def cycles(mnemonic: str) -> int:
    return FIXED.get(mnemonic, 1)


def worst_path(code: list[tuple[int, int, str, str]]) -> int:
    """Longest path in cycles from the first instruction to a reti (ValueError on a loop or an
    exit that is not a reti)."""
    index = {addr: i for i, (addr, *_rest) in enumerate(code)}

    def target(operands: str) -> int:
        m = re.search(r"\.([+-]\d+)", operands)
        if not m:
            raise ValueError(f"cannot read a branch target from {operands!r}")
        return int(m.group(1))

    @lru_cache(maxsize=None)
    def longest(i: int, depth: int = 0) -> int:
        if depth > len(code):
            raise ValueError("a loop in an interrupt handler")
        addr, size, mn, ops = code[i]
        if mn == "reti":
            return cycles(mn)
        if mn in ("ret", "ijmp", "eijmp", "jmp", "call", "rcall", "icall", "eicall"):
            raise ValueError(f"{mn} at 0x{addr:x}: handlers must be leaf code ending in reti")
        nxt = i + 1
        if mn == "rjmp":
            dest = index[addr + 2 + target(ops)]
            if dest <= i:
                raise ValueError(f"backward jump at 0x{addr:x}: a loop")
            return cycles(mn) + longest(dest, depth + 1)
        if mn.startswith("br"):
            dest = index[addr + 2 + target(ops)]
            if dest <= i:
                raise ValueError(f"backward branch at 0x{addr:x}: a loop")
            return max(1 + longest(nxt, depth + 1), 2 + longest(dest, depth + 1))
        if mn in SKIPS:
            skipped_size = code[nxt][1]
            return max(1 + longest(nxt, depth + 1), (2 if skipped_size == 2 else 3) + longest(nxt + 1, depth + 1))
        return cycles(mn) + longest(nxt, depth + 1)

    return longest(0)


def cycles_to_first_port_read(code: list[tuple[int, int, str, str]], port_io: str = "0x03") -> int:
    """Cycles from the handler's entry to the instruction that reads the port (PINB = I/O 0x03)."""
    total = 0
    for _addr, _size, mn, ops in code:
        if mn == "in" and ops.replace(" ", "").endswith("," + port_io):
            return total
        total += cycles(mn)
    raise ValueError("the encoder handler never reads PINB")


def report(elf: str, objdump: str) -> dict:
    handlers = disassemble(elf, objdump)
    isr = {}
    for name, code in handlers.items():
        n = int(name.split("_")[-1])
        if code and code[0][2] == "jmp":     # __vector_default and friends: not handlers we wrote
            continue
        isr[n] = {"name": VECTOR_NAMES.get(n, name), "cycles": worst_path(code),
                  "branch_free": not any(mn.startswith("br") or mn in SKIPS for _a, _s, mn, _o in code)}
    enc = isr[ENCODER_VECTOR]["cycles"]
    to_read = cycles_to_first_port_read(handlers[f"__vector_{ENCODER_VECTOR}"])
    other = max((v["cycles"] for k, v in isr.items() if k != ENCODER_VECTOR), default=0)
    # Longest time between two reads of PINB while edges keep coming: the rest of this handler
    # after its read, one main-loop instruction (the AVR runs one after every reti), another
    # handler that won the race with its response, our response, and our code up to the read.
    gap = (enc - to_read) + LONGEST_INSTRUCTION_CYCLES + (RESPONSE_CYCLES + other) + RESPONSE_CYCLES + to_read
    edge_rate_hz = NO_LOAD_RPM_AT_12V5 * SUPPLY_V / 12.5 / 60.0 * COUNTS_PER_MOTOR_REV
    edge_interval_cycles = F_CPU_HZ / edge_rate_hz
    return {
        "f_cpu_hz": F_CPU_HZ,
        "isr_worst_cycles": {v["name"]: v["cycles"] for v in isr.values()},
        "encoder_isr_branch_free": isr[ENCODER_VECTOR]["branch_free"],
        "encoder_isr_cycles_to_port_read": to_read,
        "encoder_worst_gap_between_reads_cycles": gap,
        "encoder_worst_gap_us": gap / F_CPU_HZ * 1e6,
        "fastest_edge_rate_per_axis_hz": edge_rate_hz,
        "fastest_edge_interval_cycles": edge_interval_cycles,
        "margin_at_fastest_rate": edge_interval_cycles / gap,
        # With three axes at full speed every edge runs the handler once (simultaneous edges share one).
        "cpu_load_three_axes_at_fastest": 3 * edge_rate_hz * (enc + RESPONSE_CYCLES) / F_CPU_HZ,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("elf")
    parser.add_argument("--objdump", default="avr-objdump")
    args = parser.parse_args(argv)
    try:
        print(json.dumps(report(args.elf, args.objdump), indent=2))
    except (OSError, subprocess.CalledProcessError, ValueError, KeyError) as exc:
        print(f"isr_cycles: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
