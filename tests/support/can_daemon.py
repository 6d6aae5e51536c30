"""scorbotd with a CAN DAQ node emulator in the same process, on python-can's virtual bus.

The virtual bus lives inside one process, so the end-to-end CAN tests start this script: it
starts the node (``drivers.emulators.can_daq``) on a channel, then runs the real service
(``daemon.service.main``) with the remaining arguments; the daemon's config must point the
daq-can driver at ``interface: virtual`` and that channel.  Lines on stdin act on the node from
the test: ``silent_stop`` (stopped without a heartbeat), ``reboot``.

Usage: python tests/support/can_daemon.py --channel CH [--sim JSON] [--peer JSON] -- SCORBOTD-ARGS...
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from config.schema import build  # noqa: E402
from controller.arm import ArmConfig  # noqa: E402
from drivers.emulators.can_daq import EmulatorHandle, NodePeer, start_emulator_thread  # noqa: E402
from drivers.sim_arm import SimArmOptions  # noqa: E402


def _commands(handle: EmulatorHandle) -> None:
    actions = {"silent_stop": handle.stop_silently, "reboot": handle.reboot}
    for line in sys.stdin:
        action = actions.get(line.strip())
        if action is not None:
            action()


def main() -> int:
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(prog="can_daemon")
    p.add_argument("--channel", required=True)
    p.add_argument("--arm", help="arm YAML of the simulated arm (default: the shipped one)")
    p.add_argument("--sim", default="{}", help="SimArmOptions as JSON")
    p.add_argument("--peer", default="{}", help="NodePeer options as JSON")
    args = p.parse_args(argv[:split])
    from config.files import read_yaml

    arm = build(ArmConfig, read_yaml(args.arm), source=args.arm) if args.arm else ArmConfig()
    sim = build(SimArmOptions, json.loads(args.sim), source="--sim")
    peer = build(NodePeer, json.loads(args.peer), source="--peer")
    handle = start_emulator_thread(arm, "virtual", args.channel, 1, sim, peer=peer)
    threading.Thread(target=_commands, args=(handle,), daemon=True).start()
    from daemon.service import main as scorbotd

    try:
        return scorbotd(argv[split + 1:])
    finally:
        handle.stop()


if __name__ == "__main__":
    sys.exit(main())
