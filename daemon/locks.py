"""Advisory locks (flock) that keep one daemon per socket and per device, and mark run
directories that a live daemon is recording.

- :class:`InstanceLock`: a lock file that names its holder's pid.  scorbotd takes one beside its
  socket (``<socket>.lock`` in the runtime directory) and one named after its device
  (``device-<serial port or CAN channel>.lock``, same directory) before it touches either; a
  second daemon is refused with a message naming the first one's pid.
- :func:`lock_directory` / :func:`directory_in_use`: a run directory is locked while it records,
  so a daemon that starts meanwhile does not close it as a cut-short run.

The kernel drops every flock when its process dies (SIGKILL included): a stale lock file is
never a problem, and nothing here ever deletes another process's lock file.
"""
from __future__ import annotations

import fcntl
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any


class AlreadyRunning(OSError):
    """Another live process holds the lock (the message names it and its pid)."""


class InstanceLock:
    """An exclusive flock on ``path`` holding the owner's pid; :meth:`acquire` once, :meth:`release`
    (idempotent) or process exit frees it.

    Args:
        path: the lock file (created, 0644).
        what: what the lock guards, for the refusal ("the socket /run/scorbot/scorbotd.sock").
    """

    def __init__(self, path: str | Path, what: str) -> None:
        self.path = Path(path)
        self.what = what
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock and write our pid into it.

        Raises:
            AlreadyRunning: another process holds it (its pid in the message).
            OSError: the lock file cannot be created (the folder is missing or not writable).
        """
        if self._fd is not None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"pid {holder}" if holder else "another process"
            raise AlreadyRunning(f"another scorbotd ({who}) already holds {self.what} (lock {self.path}); "
                                 "stop it first (systemctl stop scorbotd, or kill that pid) or choose "
                                 "another --socket / device") from None
        except OSError:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)       # closing drops the flock; the file stays (harmless, reused)
            self._fd = None

    def __enter__(self) -> "InstanceLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def device_name(driver: str, options: Mapping[str, Any]) -> str | None:
    """The device a driver's options name, as a lock-file-safe name; None for a driver without
    a shared device (loopback: its simulated arm lives in the daemon's own process).

    A serial port is resolved through its symlinks (/dev/serial/by-id/... and /dev/ttyACM0 are
    one device); a CAN channel is named with its interface.
    """
    if driver == "scorbot-serial":
        port = str(options.get("port", ""))
        if not port:
            return None
        if "://" not in port:
            port = os.path.realpath(port)
        return "serial-" + _safe(port)
    if driver == "daq-can":
        return "can-" + _safe(f"{options.get('interface', 'socketcan')}-{options.get('channel', 'can0')}")
    return None


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("._") or "device"


def service_locks(socket_path: Path, driver: str, options: Mapping[str, Any]) -> list[InstanceLock]:
    """The locks scorbotd takes at start, in order: its socket's, then its device's (both in
    the socket's folder, the runtime directory)."""
    locks = [InstanceLock(socket_path.with_name(socket_path.name + ".lock"), f"the socket {socket_path}")]
    device = device_name(driver, options)
    if device is not None:
        locks.append(InstanceLock(socket_path.parent / f"device-{device}.lock",
                                  f"the {driver} device {device}"))
    return locks


def lock_directory(path: Path) -> int:
    """An exclusive flock on the directory itself; returns the descriptor (:func:`unlock` it).

    Raises:
        OSError: the directory cannot be opened, or another process holds it.
    """
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise
    return fd


def unlock(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass


def directory_in_use(path: Path) -> bool:
    """True while some live process holds :func:`lock_directory` on ``path``."""
    try:
        fd = lock_directory(path)
    except BlockingIOError:
        return True
    except OSError:
        return False          # cannot even open it: nobody records there
    unlock(fd)
    return False
