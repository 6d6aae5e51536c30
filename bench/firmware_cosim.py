"""Figures of the serial box firmware and its simavr co-simulation, as JSON.

- ``size``: flash and RAM of the ELF (avr-size);
- ``isr``: worst-case cycles of every interrupt handler and the encoder bound
  (firmware/tools/isr_cycles.py);
- ``exchange_avr_us``: one READ and one COMMAND exchange in AVR time at 1,000,000 baud: the
  request's transmission (10 us a byte) plus the simulated time from its last byte into the UART
  to the reply's last byte out, median and max over ``--requests`` exchanges;
- ``speed``: AVR time per wall time of the free-running co-simulation with the SimArm plant in
  the loop, idle and with all three encoders at the fastest edge rate;
- ``--paper``: scorbotd on the scorbot-serial deployment through the firmware, real time:
  start, home, the paper's trajectory with DHP (about 45 s plus homing), the run's result.

Needs ``make -C firmware`` (gcc-avr, avr-libc, simavr, libsimavr-dev, libelf-dev).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from drivers import serial_codec as wire  # noqa: E402
from drivers.emulators.firmware_box import BUILD_DIR, F_CPU_HZ, FIRMWARE_DIR  # noqa: E402
from support.firmware_link import FirmwareLink  # noqa: E402

ELF = BUILD_DIR / "scorbot-box.elf"
FASTEST_EDGES_PER_S = 5900 * 24 / 12.5 / 60 * 80


def size() -> dict:
    out = subprocess.run(["avr-size", "-A", str(ELF)], check=True, capture_output=True, text=True).stdout
    sections = {ln.split()[0]: int(ln.split()[1]) for ln in out.splitlines() if ln.startswith(".")}
    flash = sections.get(".text", 0) + sections.get(".data", 0)
    ram = sections.get(".data", 0) + sections.get(".bss", 0) + sections.get(".noinit", 0)
    return {"flash_bytes": flash, "flash_of_256k": flash / 262144, "ram_bytes": ram, "ram_of_8k": ram / 8192}


def isr() -> dict:
    spec = importlib.util.spec_from_file_location("isr_cycles", FIRMWARE_DIR / "tools" / "isr_cycles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.report(str(ELF), "avr-objdump")


def exchanges(n: int) -> dict:
    link = FirmwareLink(realtime=False)
    try:
        link.request(wire.SetWatchdog(1000))
        link.request(wire.Enable(0b111))
        out = {}
        for name, msg in (("READ", wire.Read()), ("COMMAND", wire.Command((200, -200, 100)))):
            rts = []
            for _ in range(n):
                link.request(msg)
                link.box.wait_cycles(1)       # the step that saw the reply reports its time
                request_us = len(msg.encode()) * 10.0
                rts.append(request_us + link.box.rt_cycles / F_CPU_HZ * 1e6)
            out[name] = {"median_us": statistics.median(rts), "max_us": max(rts)}
        return out
    finally:
        link.close()


def speed(seconds: float) -> dict:
    out = {}
    for case in ("idle", "encoders_at_fastest_rate"):
        link = FirmwareLink(realtime=False)
        try:
            if case != "idle":
                t0 = link.box.avr_time_s
                link.box.override_encoders(lambda t: tuple(int(s * FASTEST_EDGES_PER_S * (t - t0)) for s in (1, -1, 1)))
            link.box.wait_cycles(F_CPU_HZ // 10)
            a0, w0 = link.box.avr_time_s, time.monotonic()
            time.sleep(seconds)
            a1, w1 = link.box.avr_time_s, time.monotonic()
            out[case] = {"avr_s_per_wall_s": (a1 - a0) / (w1 - w0)}
        finally:
            link.close()
    return out


def paper() -> dict:
    from daemon.telemetry import load_run
    from support.firmware_daemon import FirmwareDaemon

    with tempfile.TemporaryDirectory() as tmp:
        d = FirmwareDaemon(Path(tmp))
        try:
            t0 = time.monotonic()
            steps = [("start",), ("home", "--wait"), ("run", "paper", "--controller", "dhp", "--wait")]
            codes = [d.ctl(*s)[0] for s in steps]
            wall = time.monotonic() - t0
            runs = [p for p in d.run_dir.iterdir() if p.name.endswith("-paper-dhp")]
            result = load_run(runs[0]).result if runs else None
            avr = d.box.avr_time_s
        finally:
            d.close()
    return {"exit_codes": dict(zip(("start", "home", "run"), codes)), "wall_s": wall, "avr_s": avr,
            "end_reason": result and result.get("end_reason"), "indices": result and result.get("indices")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--requests", type=int, default=200, help="exchanges per message type")
    p.add_argument("--seconds", type=float, default=2.0, help="wall time per speed case")
    p.add_argument("--paper", action="store_true", help="also the whole paper run through scorbotd (about 2 min)")
    args = p.parse_args(argv)
    if not ELF.exists():
        print(f"firmware_cosim: {ELF} is missing; run `make -C {FIRMWARE_DIR}`", file=sys.stderr)
        return 2
    report = {"size": size(), "isr": isr(), "exchange_avr_us": exchanges(args.requests), "speed": speed(args.seconds)}
    if args.paper:
        report["paper"] = paper()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
