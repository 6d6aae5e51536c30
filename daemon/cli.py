"""scorbotctl: the operator's command line, a client of scorbotd's socket (docs/operations.md).

Every command ends in one :class:`Outcome`: with ``--json`` it is printed as ONE envelope
``{"ok", "code", "message", "data"}`` on stdout (errors found by scorbotctl itself too: the
daemon unreachable, a bad file, bad usage); without it, the text goes to stdout on success and
the message to stderr on failure.  Exit codes (by ``code``, :func:`exit_code`): 0 done, or the
wanted state already held; 1 refused or did not finish (the message says why and what to do);
2 bad usage, a bad file, or the daemon is unreachable.

Only the standard library and the wire format are imported at start (``scorbotctl estop`` must
be quick: bench/cli_startup.py); the numerical layers load in the commands that need them.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn, TextIO

from config.paths import client_socket_path
from config.schema import ConfigError
from daemon import cli_format, protocol
from daemon.protocol import Reply
from daemon.run_outcome import cut_short_note, telemetry_problem

EXIT_OK, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
#: Poll period [s] of --wait and watch: a few updates per second is plenty for a person.
POLL_S = 0.2
#: Longest wait of ``run --wait`` for the run's final result once the run has ended [s]: the
#: writer computes it within a cycle or two; longer means a stuck disk, which is then reported.
FINAL_WAIT_S = 30.0
#: Safety states in which an activity (homing, a run, its stop) is still going on.
BUSY_STATES = frozenset({"HOMING", "RUNNING", "STOPPING", "COMMISSIONING"})

# Codes scorbotctl gives itself (the daemon's are protocol.CODES).
USAGE = "usage"                 # a bad command line
BAD_FILE = "bad_file"           # a file named on the command line is unreadable or invalid
UNREACHABLE = "unreachable"     # no daemon answers on the socket
NOT_FINISHED = "not_finished"   # home/run --wait: the activity ended otherwise than done
INTERRUPTED = "interrupted"     # Ctrl-C while waiting (the daemon carries on)
FAILED = "failed"               # a local step failed (an unreadable recorded run)
CLIENT_CODES = (USAGE, BAD_FILE, UNREACHABLE, NOT_FINISHED, INTERRUPTED, FAILED)
#: Codes that mean "the request itself was wrong": exit 2 like bad usage.
_USAGE_CODES = frozenset({USAGE, BAD_FILE, UNREACHABLE, protocol.BAD_REQUEST, protocol.BAD_JSON,
                          protocol.UNKNOWN_COMMAND, protocol.UNSUPPORTED_VERSION, protocol.TOO_LARGE})


def exit_code(code: str) -> int:
    """The exit status for an outcome's code: 0 ok, 2 usage/file/unreachable/malformed, else 1."""
    if code == protocol.OK:
        return EXIT_OK
    return EXIT_USAGE if code in _USAGE_CODES else EXIT_REFUSED


@dataclass(frozen=True)
class Outcome:
    """How one command ended: the envelope's fields and the human text (on stdout, success or
    not: a run that did not finish still shows its result; the message of a failure goes to
    stderr).  ``streamed``: the command printed its output as it went (watch), so nothing more
    is printed."""

    ok: bool
    code: str
    message: str = ""
    data: Any = None
    text: str | None = None
    streamed: bool = False

    @staticmethod
    def of(reply: Reply, text: str | None = None) -> "Outcome":
        return Outcome(reply.ok, reply.code, reply.message, reply.data, text)

    @staticmethod
    def error(code: str, message: str, data: Any = None) -> "Outcome":
        return Outcome(False, code, message, data)

    def envelope(self) -> dict[str, Any]:
        return {"ok": self.ok, "code": self.code, "message": self.message,
                "data": {} if self.data is None else self.data}


class UsageError(Exception):
    """A bad command line (raised by the parser instead of printing and exiting)."""


class DaemonUnreachable(OSError):
    """No daemon answers on the socket (missing, refused, permission denied, or it went away)."""


class Client:
    """A connection to scorbotd; :meth:`request` sends one command and returns the reply.

    Raises:
        DaemonUnreachable: the socket cannot be reached or the daemon closed it mid-reply.
    """

    def __init__(self, path: str | Path, timeout_s: float = 10.0) -> None:
        self.path = Path(path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(str(self.path))
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            self._sock.close()
            raise DaemonUnreachable(f"no scorbotd is listening on {self.path} ({exc.strerror}); start it "
                                    "(systemctl start scorbotd) or pass --socket / SCORBOT_SOCKET") from exc
        except PermissionError as exc:
            self._sock.close()
            raise DaemonUnreachable(f"permission denied on {self.path}: join the socket's group "
                                    "(usermod -aG scorbot $USER, then log in again)") from exc
        except OSError as exc:
            self._sock.close()
            raise DaemonUnreachable(f"cannot connect to {self.path}: {exc}") from exc
        self._buf = b""
        self._next_id = 0

    def request(self, cmd: str, args: dict[str, Any] | None = None) -> Reply:
        self._next_id += 1
        try:
            try:
                self._sock.sendall(protocol.encode_request(cmd, args, self._next_id))
            except BrokenPipeError:
                pass          # the daemon may have answered and closed (too many clients): read it
            while b"\n" not in self._buf:
                chunk = self._sock.recv(1 << 16)
                if not chunk:
                    raise DaemonUnreachable(f"scorbotd closed the connection on {self.path} (did it stop?)")
                self._buf += chunk
        except TimeoutError as exc:
            raise DaemonUnreachable(f"scorbotd on {self.path} did not answer '{cmd}' in time") from exc
        except (BrokenPipeError, ConnectionResetError) as exc:
            raise DaemonUnreachable(f"scorbotd closed the connection on {self.path} (did it stop?)") from exc
        line, _, self._buf = self._buf.partition(b"\n")
        try:
            return protocol.decode_reply(line)
        except protocol.ProtocolError as exc:
            raise DaemonUnreachable(f"unreadable reply from {self.path}: {exc.message}") from exc

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- the commands

class Ctl:
    """One scorbotctl invocation: the parsed options, the output streams and the client."""

    def __init__(self, args: argparse.Namespace, out: TextIO, err: TextIO, argv: Sequence[str] = ()) -> None:
        self.args, self.out, self.err = args, out, err
        self._client: Client | None = None
        self.argv = list(argv)

    @property
    def command_line(self) -> str:
        """This invocation as a person would retype it (for the reports it makes)."""
        from daemon.report_index import command_line

        return command_line(self.argv)

    @property
    def client(self) -> Client:
        if self._client is None:
            self._client = Client(self.args.socket or client_socket_path(), timeout_s=self.args.timeout)
        return self._client

    def close(self) -> None:
        if self._client is not None:
            self._client.close()

    def status(self) -> Outcome:
        reply = self.client.request("status")
        return Outcome.of(reply, cli_format.format_status(reply.data or {}) if reply.ok else None)

    def simple(self) -> Outcome:
        """start, stop, reset, estop, home [--wait]."""
        before = None
        if getattr(self.args, "wait", False):
            before = (self.client.request("status").data or {}).get("last_result")
        reply = self.client.request(self.args.command)
        if not reply.ok or not getattr(self.args, "wait", False) or (reply.data or {}).get("changed") is False:
            return Outcome.of(reply)
        if not self.args.json:
            print(reply.message or "ok", file=self.out)
        final = self.wait_idle(reply_before=before)
        if final.get("state") in ("FAULT", "ESTOP") or not all(final.get("homed") or [False]):
            return Outcome.error(NOT_FINISHED, f"home did not complete: {cli_format.format_status(final)}", final)
        return Outcome(True, protocol.OK, "homed", final, "homed")

    def stop_now(self) -> Outcome:
        """stop and estop: straight to the loop process's stop socket (no connection slot, no
        server process in the way), confirmed by the loop's answer with the resulting state;
        the operator socket only when the daemon has no stop socket."""
        from daemon.ipc import stop_datagram

        path = stop_datagram.stop_socket_path(self.args.socket or client_socket_path())
        try:
            answer = stop_datagram.send(path, self.args.command, timeout_s=min(self.args.timeout, 5.0))
        except (FileNotFoundError, ConnectionRefusedError):
            return self.simple()
        except PermissionError as exc:
            raise DaemonUnreachable(f"permission denied on {path}: join the socket's group "
                                    "(usermod -aG scorbot $USER, then log in again)") from exc
        except TimeoutError as exc:
            raise DaemonUnreachable(str(exc)) from exc
        data = {"state": answer.state, "cycle": answer.cycle, "via": "stop socket", "datagrams": answer.tries,
                "latency_s": max(0, answer.taken_ns - answer.sent_ns) * 1e-9}
        return Outcome.of(Reply(answer.ok, protocol.OK if answer.ok else protocol.REFUSED, answer.message, data))

    def run(self) -> Outcome:
        from config.loader import is_trajectory_name

        spec_: Any = self.args.trajectory
        source: Path | None = None
        if not is_trajectory_name(spec_):
            loaded = self._read_trajectory_file(Path(spec_).expanduser())
            if isinstance(loaded, Outcome):
                return loaded
            source, spec_ = Path(spec_).expanduser(), loaded
        before = (self.client.request("status").data or {}).get("last_result")
        reply = self.client.request("run", {"trajectory": spec_, "controller": self.args.controller})
        if not reply.ok:
            return self._located_refusal(reply, source)
        if not self.args.wait:
            return Outcome.of(reply)
        final = self.wait_final(self.wait_idle(reply_before=before), run_dir=(reply.data or {}).get("run_dir"))
        result = final.get("last_result") or {}
        changed = settings_changed_of_result(result) if result else {}
        text = (cli_format.format_result(result, final.get("driver"), settings_changed=changed)
                if result else cli_format.format_status(final))
        if result:
            result = {**result, "settings_changed": changed}
        if result and not result.get("final"):
            tel = final.get("telemetry") or {}
            return Outcome(False, NOT_FINISHED, f"the run ended ({result.get('end_reason')}) but its result is not "
                           f"final after {FINAL_WAIT_S:g} s: the telemetry writer has not computed it "
                           f"({cli_format.format_telemetry(tel) if tel else 'no telemetry status'})", result, text)
        problem = telemetry_problem(result)
        if problem:
            return Outcome(False, NOT_FINISHED, problem, result, text)
        reason = result.get("end_reason")
        if reason == "finished":
            return Outcome(True, protocol.OK, f"run {result.get('trajectory')} with {result.get('controller')}: "
                           "finished", result, text)
        return Outcome(False, NOT_FINISHED, f"run did not finish: {reason or 'no result'}", result, text)

    def _read_trajectory_file(self, path: Path) -> Any:
        """The parsed content of a trajectory file, or the Outcome of why it cannot be sent.  The
        daemon takes only shipped names or content (it opens no file a client names, and may not
        see the operator's files anyway).  Read with the daemon's own limits (size, duplicate
        keys, alias expansion); a non-finite number is refused here, as JSON cannot carry it."""
        from config.files import read_yaml

        try:
            data = read_yaml(path)
        except ConfigError as exc:
            return Outcome.error(BAD_FILE, str(exc))
        bad = _first_non_finite(data)
        if bad is not None:
            key, value = bad
            exc = ConfigError(str(path), key, value, "expected a finite number")
            return Outcome.error(BAD_FILE, str(_with_line(exc, path)))
        return data

    def _located_refusal(self, reply: Reply, source: Path | None) -> Outcome:
        """A refused run of a file: the daemon named the key path in the content it was sent;
        say which file and line that is."""
        where = (reply.data or {}).get("error") if isinstance(reply.data, dict) else None
        if source is None or not isinstance(where, dict) or not isinstance(where.get("key"), str):
            return Outcome.of(reply)
        exc = ConfigError(str(source), where["key"], where.get("value"), str(where.get("allowed", "")))
        return Outcome(False, reply.code, f"bad trajectory: {_with_line(exc, source)}", reply.data)

    def wait_final(self, status: dict[str, Any], run_dir: str | None) -> dict[str, Any]:
        """Poll status until the last result is the writer's final one for ``run_dir`` (indices
        over every record, the telemetry outcome), at most :data:`FINAL_WAIT_S`: never an early
        read of it.  A daemon without that field (older) is taken as final."""
        deadline = time.monotonic() + FINAL_WAIT_S
        while True:
            result = status.get("last_result") or {}
            if "final" not in result or (result.get("final") and result.get("run_dir") == run_dir):
                return status
            if time.monotonic() > deadline:
                return status
            time.sleep(POLL_S)
            status = self.client.request("status").data or {}

    def commission(self) -> Outcome:
        """Pulse the joints and report; with --write record the inferred directions (only when
        every joint measured was plausible)."""
        before = (self.client.request("status").data or {}).get("commission")
        args = {"joint": self.args.joint} if self.args.joint is not None else {}
        reply = self.client.request("commission", args)
        if not reply.ok:
            return Outcome.of(reply)
        if not self.args.json:
            print(reply.message or "commissioning", file=self.out)
        report = self._wait_commission(before)
        text = cli_format.format_commission(report)
        data: dict[str, Any] = {"report": report, "written": None}
        if not report.get("ok"):
            message = f"commissioning ended with a joint not plausible: {report.get('reason') or report.get('end')}"
            if self.args.write:
                message += f"; nothing written to {self.args.write}"
            return Outcome(False, NOT_FINISHED, message, data, text)
        if not self.args.write:
            return Outcome(True, protocol.OK, "commissioned: every joint measured is plausible", data, text)
        written, message = self._write_directions(report)
        if written is None:
            return Outcome(False, BAD_FILE, message, data, text)
        data["written"] = written
        return Outcome(True, protocol.OK, message, data, f"{text}\n{message}")

    def _wait_commission(self, before: Any) -> dict[str, Any]:
        """Poll status until a new commissioning report has ended."""
        t_before = (before or {}).get("started_s")
        while True:
            status = self.client.request("status").data or {}
            report = status.get("commission") or {}
            if report and report.get("started_s") != t_before and report.get("end") != "running" \
                    and status.get("state") != "COMMISSIONING":
                return report
            time.sleep(POLL_S)

    def _write_directions(self, report: dict[str, Any]) -> tuple[dict[str, Any] | None, str]:
        from config.deployment_edit import set_motor_direction

        new = report["inferred_direction"]
        try:
            old, written = set_motor_direction(self.args.write, new)
        except ConfigError as exc:
            return None, f"--write: {exc}"
        before = list(old) if old is not None else report["configured_direction"]
        changed = [j + 1 for j in range(3) if before[j] != written[j]]
        where = self.args.write
        if changed:
            message = (f"{where}: motor_direction {before} -> {list(written)} (joint(s) "
                       f"{', '.join(map(str, changed))} changed); restart scorbotd to use it")
        else:
            message = f"{where}: motor_direction {list(written)} (unchanged)"
        return {"file": str(where), "before": before, "after": list(written), "changed_joints": changed,
                "message": message}, message

    def wait_idle(self, reply_before: Any) -> dict[str, Any]:
        """Poll status (a progress bar on stderr) until nothing is in progress.  An activity counts
        as over once it was seen, once a new result differs from ``reply_before``, or after a
        grace second (the reply comes a moment before the loop publishes the new state)."""
        seen, started, shown, label = False, time.monotonic(), -1.0, ""
        tty = self.err.isatty()
        while True:
            status = self.client.request("status").data or {}
            run = status.get("run")
            if run:
                seen = True
                label = f"{run.get('trajectory')}/{run.get('controller')}"
                fraction = max(shown, float(run.get("progress") or 0.0))   # the stop phase reads 0
                if tty or fraction >= shown + 0.1:                        # a log gets a line per 10 %
                    self._bar(fraction, label, tty)
                    shown = fraction
            busy = bool(run) or status.get("state") in BUSY_STATES
            changed = status.get("last_result") != reply_before
            if not busy and (seen or changed or time.monotonic() - started > 1.0):
                if seen:
                    last = status.get("last_result") or {}
                    if last.get("end_reason") == "finished" or (label.startswith("homing") and all(
                            status.get("homed") or [False])):
                        self._bar(1.0, label, tty)      # the last poll fell before the end: show it
                    if tty:
                        print(file=self.err)
                return status
            time.sleep(POLL_S)

    def _bar(self, fraction: float, label: str, tty: bool) -> None:
        print(("\r" if tty else "") + cli_format.progress_bar(fraction, label), end="" if tty else "\n",
              file=self.err, flush=True)

    def watch(self) -> Outcome:
        n = 0
        try:
            while self.args.count is None or n < self.args.count:
                reply = self.client.request("status")
                status = reply.data or {}
                line = (json.dumps(Outcome.of(reply).envelope()) if self.args.json
                        else cli_format.format_watch_line(status))
                print(line, file=self.out, flush=True)
                n += 1
                time.sleep(self.args.interval)
        except KeyboardInterrupt:
            pass
        return Outcome(True, protocol.OK, f"{n} updates", streamed=True)

    def runs(self) -> Outcome:
        if self.args.prune:
            reply = self.client.request("prune", {"keep": self.args.keep})
            return Outcome.of(reply, cli_format.format_prune(reply.data or {}) if reply.ok else None)
        reply = self.client.request("runs")
        return Outcome.of(reply, cli_format.format_runs((reply.data or {}).get("runs", [])) if reply.ok else None)

    def run_path(self) -> Path | Outcome:
        """``args.run`` as a run directory: a folder here, else a run the daemon lists by that name
        or path (else the Outcome saying it is neither)."""
        path = Path(self.args.run)
        if path.is_dir():
            return path
        if os.sep in self.args.run or path.exists():      # a path, not a run's name: no daemon to ask
            return Outcome.error(BAD_FILE, f"{self.args.run!r} is not a run directory")
        runs = (self.client.request("runs").data or {}).get("runs", [])
        match = [r for r in runs if self.args.run in (r.get("name"), r.get("path"))]
        if not match:
            return Outcome.error(BAD_FILE, f"no run directory {self.args.run!r} here or in the daemon's runs "
                                 "(see scorbotctl runs)")
        return Path(match[-1]["path"])

    def export(self) -> Outcome:
        from daemon import telemetry
        from research.export import ExportError, export

        path = self.run_path()
        if isinstance(path, Outcome):
            return path
        target = Path(self.args.out or f"{path.name}.{self.args.format}")
        try:
            run = telemetry.load_run(path)
            written = export(run, target, self.args.format, overwrite=self.args.force)
        except ExportError as exc:
            return Outcome.error(USAGE, str(exc))
        except (ImportError, OSError, ValueError) as exc:        # ValueError: TelemetryError
            return Outcome.error(FAILED, str(exc))
        records = int(len(run.data["t_s"]))
        message = f"{records} records of {path.name} written to {written}"
        return Outcome(True, protocol.OK, message, {"run_dir": str(path), "format": self.args.format,
                                                   "file": str(written), "records": records}, message)

    def report(self) -> Outcome:
        from controller.indices import format_comparison
        from daemon import telemetry

        path = self.run_path()
        if isinstance(path, Outcome):
            return path
        try:
            run = telemetry.load_run(path)
            indices = telemetry.run_indices(run)
        except ValueError as exc:                 # TelemetryError, or no trajectory phase
            return Outcome.error(FAILED, str(exc))
        driver = ((run.header.get("config") or {}).get("driver") or {}).get("name")
        realism = bool(run.header.get("realism"))
        changed = run_settings_changed(run.header)
        text = format_comparison(indices, str(run.header.get("controller", "")),
                                 ours_from=cli_format.ours_from(driver, offline=_recorded_offline(run.header),
                                                                realism=realism), settings_changed=changed)
        if run.result is None:
            note: str | None = ("unfinished: no result.json (still recording, or its daemon has not "
                                "restarted since it died)")
        else:
            note = cut_short_note(run.result) or telemetry_problem(run.result)
        if note:
            text = f"{path.name}: {note}\n{text}"
        data: dict[str, Any] = {"run_dir": str(path), "indices": indices.as_dict(), "note": note,
                                "settings_changed": changed}
        if self.args.out:
            from daemon.report_index import publish_report, report_name

            controller = str(run.header.get("controller", "run"))
            context = _run_context(run.header)
            if context.realism is None and realism:
                context = dataclasses.replace(context, realism=True)   # from its header
            try:
                folder, written = publish_report(
                    Path(self.args.out), report_name([controller], realism=context.realism, seeds=context.seeds,
                                                     plant=context.plant),
                    {controller: _Recorded(run.data, indices)}, geometry=_run_geometry(run.header),
                    title=f"{path.name} ({note})" if note else path.name, command=self.command_line, context=context)
            except (ImportError, OSError, ValueError) as exc:
                return Outcome.error(FAILED, f"report: {exc}", data)
            text += f"\n{len(written)} files written to {folder} (all reports: {folder.parent / 'index.html'})"
            data["report_dir"] = str(folder)
        return Outcome(True, protocol.OK, f"indices of {path.name}", data, text)

    def simulate(self) -> Outcome:
        from config.loader import load_service_config, load_trajectory
        from daemon.simulate import deployment_plant, run_scenario

        try:
            cfg = load_service_config(self.args.config)
            traj = load_trajectory(self.args.scenario, arm=cfg.arm)
            plant = deployment_plant(cfg.driver, cfg.driver_options, self.args.plant)
        except (ConfigError, ValueError) as exc:
            return Outcome.error(BAD_FILE, str(exc))
        settings = simulation_settings(realism=self.args.realism, seed=self.args.seed, plant=plant.name)
        changed = controllers_changed(cfg.controllers, [self.args.controller])
        result = run_scenario(traj, self.args.controller, arm=cfg.arm, controllers=cfg.controllers,
                              seed=self.args.seed, realism=self.args.realism, plant=plant,
                              run_root=Path(self.args.report) / "runs" if self.args.report else None,
                              config_snapshot={**cfg.snapshot(), "simulate": settings})
        folder = None
        if self.args.report:
            from daemon.report import ReportContext
            from daemon.report_index import publish_report, report_name

            context = ReportContext(realism=self.args.realism, seeds=(self.args.seed,), plant=_shown(plant.name),
                                    settings_changed=changed)
            try:
                folder, _ = publish_report(
                    Path(self.args.report), report_name([self.args.controller], realism=self.args.realism,
                                                        seeds=(self.args.seed,), plant=_shown(plant.name)),
                    {self.args.controller: result}, geometry=cfg.arm.geometry,
                    title=f"simulated {self.args.scenario}", command=self.command_line, context=context)
            except (ImportError, OSError, ValueError) as exc:
                return Outcome.error(FAILED, f"simulate: {exc}")
        from controller.indices import format_comparison

        data = {"scenario": self.args.scenario, "controller": self.args.controller, "seed": self.args.seed,
                "realism": self.args.realism, "plant": plant.name, "steps": result.steps,
                "sim_time_s": result.sim_time_s, "wall_s": result.wall_s,
                "metrics": cli_format.metrics_json(result.indices)}
        if folder:
            data["report_dir"] = str(folder)
        message = (f"simulated {self.args.scenario} with {self.args.controller} on the {plant.name} plant: "
                   f"{result.steps} steps, {result.sim_time_s:.2f} s simulated in {result.wall_s:.2f} s")
        data["settings_changed"] = changed
        text = message + "\n" + format_comparison(result.indices, self.args.controller,
                                                  ours_from=cli_format.ours_from(offline=True,
                                                                                 realism=self.args.realism),
                                                  settings_changed=changed)
        if folder:
            text += f"\nreport in {folder} (all reports: {folder.parent / 'index.html'})"
        return Outcome(True, protocol.OK, message, data, text)

    def compare(self) -> Outcome:
        from config.loader import load_service_config, load_trajectory
        from daemon.simulate import ScenarioError, deployment_plant
        from research.compare import CompareUsageError, parse_controllers, parse_seeds, run_comparison

        try:
            names = parse_controllers(self.args.controllers)
            seeds = parse_seeds(self.args.seeds)
        except (CompareUsageError, ValueError) as exc:
            return Outcome.error(USAGE, f"compare: {exc}")
        try:
            cfg = load_service_config(self.args.config)
            traj = load_trajectory(self.args.scenario, arm=cfg.arm)
            plant = deployment_plant(cfg.driver, cfg.driver_options, self.args.plant)
        except (ConfigError, ValueError) as exc:
            return Outcome.error(BAD_FILE, f"compare: {exc}")
        tty = self.err.isatty()

        def progress(done: int, total: int, label: str) -> None:
            print(("\r" if tty else "") + cli_format.progress_bar(done / total, f"compare {done}/{total} {label:<14}"),
                  end="" if tty and done < total else "\n", file=self.err, flush=True)

        changed = controllers_changed(cfg.controllers, names)
        try:
            comparison = run_comparison(traj, names, seeds, arm=cfg.arm, controllers_config=cfg.controllers,
                                        realism=self.args.realism, progress=progress, plant=plant)
        except ScenarioError as exc:
            return Outcome.error(FAILED, f"compare: {exc}")
        folder = None
        if self.args.report:
            from daemon.report import ReportContext
            from daemon.report_index import publish_report, report_name

            context = ReportContext(realism=self.args.realism, seeds=seeds, plant=_shown(plant.name),
                                    settings_changed=changed)
            try:
                folder, _ = publish_report(
                    Path(self.args.report), report_name(names, realism=self.args.realism, seeds=seeds,
                                                        plant=_shown(plant.name)),
                    comparison.first_runs, geometry=cfg.arm.geometry, title=f"compared on {self.args.scenario}",
                    command=self.command_line, context=context, seed_indices=comparison.summaries,
                    extra={"settings": {"scenario": self.args.scenario, "controllers": list(names),
                                        "seeds": list(seeds), "realism": self.args.realism,
                                        "plant": plant.name}})
            except (ImportError, OSError, ValueError) as exc:
                return Outcome.error(FAILED, f"compare: {exc}")
        from controller.indices import settings_note
        from daemon.report_tables import indices_markdown

        doc = {"scenario": self.args.scenario, "controllers": list(names), "seeds": list(seeds),
               "realism": self.args.realism, "plant": plant.name, "wall_s": comparison.wall_s,
               "report_dir": str(folder) if folder else None,
               "indices": {n: {"median": s.median().as_dict(), "min": s.minimum().as_dict(),
                               "max": s.maximum().as_dict(),
                               "seeds": {str(k): qi.as_dict() for k, qi in zip(s.seeds, s.per_seed)}}
                           for n, s in comparison.summaries.items()}}
        doc["settings_changed"] = changed
        text = indices_markdown(comparison.summaries, title=f"{', '.join(names)} on {self.args.scenario}, "
                                f"{'realism' if self.args.realism else 'nominal'}, {plant.name} plant, {len(seeds)} seed(s)",
                                notes=(settings_note(changed),) if changed else ())
        if folder:
            text += f"\nreport in {folder} (all reports: {folder.parent / 'index.html'})"
        return Outcome(True, protocol.OK, f"compared {', '.join(names)} on {self.args.scenario} over "
                       f"{len(seeds)} seed(s)", doc, text)

    def sweep(self) -> Outcome:
        from research.sweep import SweepError, run_sweep
        from research.sweep_spec import load_spec

        try:
            spec = load_spec(self.args.spec)
        except ConfigError as exc:
            return Outcome.error(BAD_FILE, f"sweep: {exc}")
        tty = self.err.isatty()
        shown = [-1.0]

        def progress(done: int, total: int, failed: int) -> None:
            fraction = done / total if total else 1.0
            if tty or fraction >= shown[0] + 0.1 or done == total:      # a log gets a line per 10 %
                label = f"sweep {done}/{total}" + (f" ({failed} failed)" if failed else "")
                print(("\r" if tty else "") + cli_format.progress_bar(fraction, label),
                      end="" if tty and done < total else "\n", file=self.err, flush=True)
                shown[0] = fraction

        out = Path(self.args.out)
        try:
            outcome = run_sweep(spec, out, workers=self.args.workers, scheduler=self.args.scheduler,
                                progress=progress, command=self.command_line)
        except SweepError as exc:
            return Outcome.error(USAGE, f"sweep: {exc}")
        except (ImportError, OSError) as exc:
            return Outcome.error(FAILED, f"sweep: {exc}")
        except KeyboardInterrupt:
            return Outcome.error(INTERRUPTED, f"sweep interrupted; the finished points are in {out}: run the same "
                                 "command again to resume")
        doc = {"out": str(out), "points": outcome.total, "skipped": outcome.skipped, "ran": outcome.ran,
               "failed": outcome.failed, "wall_s": outcome.wall_s, "figures": [str(f) for f in outcome.figures]}
        text = (f"sweep {spec.source}: {outcome.total} points, {outcome.skipped} already done, {outcome.ran} run now"
                f" ({outcome.failed} failed) in {outcome.wall_s:.1f} s; results in {out}/points.parquet and "
                f"points.csv" + (f", {len(outcome.figures)} summary figure(s)" if outcome.figures else ""))
        return Outcome(True, protocol.OK, f"sweep {spec.source}: {outcome.total} points", doc, text)


def _first_non_finite(data: Any, path: str = "") -> tuple[str, float] | None:
    """The key path and value of the first inf or nan in parsed YAML, else None (iterative)."""
    stack: list[tuple[str, Any]] = [(path, data)]
    while stack:
        key, value = stack.pop()
        if isinstance(value, float) and not math.isfinite(value):
            return key, value
        if isinstance(value, dict):
            stack.extend((f"{key}.{k}" if key else str(k), v) for k, v in reversed(list(value.items())))
        elif isinstance(value, list):
            stack.extend((f"{key}[{i}]", v) for i, v in reversed(list(enumerate(value))))
    return None


def _with_line(exc: ConfigError, path: Path) -> ConfigError:
    from config.files import located

    return located(exc, source=path)


@dataclass(frozen=True)
class _Recorded:
    """A loaded run in the shape daemon.report.write_report reads (data and indices)."""

    data: Any
    indices: Any


def simulation_settings(*, realism: bool, seed: int, plant: str | None = None) -> dict[str, Any]:
    """What an offline run records in its header beside the config (``config.simulate``), so that
    ``scorbotctl report`` can title its figures."""
    return {"realism": realism, "seed": seed, "plant": plant}


def _shown(plant: str | None) -> str | None:
    """The plant as report titles and folder names show it: only when it is not the nominal one
    (the controllers' own model), which every report without the word is."""
    return None if plant in (None, "nominal") else plant


def _run_context(header: dict[str, Any]) -> Any:
    """The report titles' context of a recorded run: realism and plant if the run recorded them
    (offline runs do), its seed, and the controller's settings that are not the article's."""
    from daemon.report import ReportContext

    sim = (header.get("config") or {}).get("simulate") or {}
    realism = sim.get("realism") if isinstance(sim.get("realism"), bool) else None
    plant = _shown(sim.get("plant")) if isinstance(sim.get("plant"), str) else None
    seed = header.get("seed")
    return ReportContext(realism=realism, seeds=(seed,) if isinstance(seed, int) else (), plant=plant,
                         settings_changed=run_settings_changed(header))


def _recorded_offline(header: Mapping[str, Any]) -> bool:
    """Whether a recorded run came from ``scorbotctl simulate`` (the simulated clock, no daemon):
    its header's config snapshot then holds the ``simulate`` settings."""
    config = header.get("config")
    return isinstance(config, Mapping) and isinstance(config.get("simulate"), Mapping)


def controllers_changed(controllers: Any, names: Sequence[str]) -> dict[str, Any]:
    """The settings of the controllers ``names`` (a ControllersConfig) that are not the article's."""
    from config.schema import to_plain
    from controller.factory import differences_from_shipped

    plain = to_plain(controllers)
    return {k: v for name in names for k, v in differences_from_shipped(plain, name).items()}


def run_settings_changed(header: Any) -> dict[str, Any]:
    """The recorded run's settings that are not the article's: its controller's, from the header's
    config snapshot, and its period when not h = 0.01 s.  Empty for what a header does not hold
    (an old run, a damaged file: any shape is taken)."""
    from controller.factory import differences_from_shipped
    from controller.indices import ARTICLE_PERIOD_S

    if not isinstance(header, Mapping):
        return {}
    config = header.get("config")
    controllers = config.get("controllers") if isinstance(config, Mapping) else None
    changed = differences_from_shipped(controllers, str(header.get("controller"))) if controllers else {}
    period = header.get("period_s")
    if isinstance(period, (int, float)) and not isinstance(period, bool) and abs(period - ARTICLE_PERIOD_S) > 1e-12:
        changed["loop.period_s"] = period
    return changed


def settings_changed_of_result(result: Mapping[str, Any]) -> dict[str, Any]:
    """As :func:`run_settings_changed` for a daemon's result, read from its run directory's
    header.json.  Empty when there is none or this client cannot read it (another machine, no
    permission, a damaged file): the note is then left out, and the result is never affected."""
    from daemon.telemetry import read_json

    run_dir = result.get("run_dir")
    if not isinstance(run_dir, str) or not run_dir:
        return {}
    try:
        return run_settings_changed(read_json(Path(run_dir) / "header.json"))
    except Exception:   # noqa: BLE001 - a note: whatever the file holds, the run's report stands
        return {}


def _run_geometry(header: dict[str, Any]) -> Geometry:
    """The arm geometry recorded in a run's header (the config snapshot), else the default."""
    from config.schema import build
    from controller.arm import Geometry

    arm = (header.get("config") or {}).get("arm") or {}
    try:
        return build(Geometry, arm.get("geometry"), source="run header")
    except ConfigError:
        return Geometry()


# --------------------------------------------------------------------------- argument parsing

class _Parser(argparse.ArgumentParser):
    """An ArgumentParser that raises :class:`UsageError` instead of printing and exiting, so a
    usage error becomes an Outcome like every other (an envelope with --json)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message}\n{self.format_usage().strip()}")


def positive_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0 (nan, inf, 0 and negatives are usage errors)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a finite number of seconds greater than 0")
    return value


def bounded_int(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: a whole number in [low, high] (e.g. a seed numpy accepts)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r}: give a whole number from {low} to {high}")
        return value
    parse.__name__ = "whole number"
    return parse


def _common_options(defaults: bool) -> argparse.ArgumentParser:
    """--socket, --json, --timeout, accepted before and after the command.  The copy on the
    subcommands suppresses its defaults so that it never overwrites a value given before."""
    common = _Parser(add_help=False)
    kw: dict[str, Any] = {} if defaults else {"default": argparse.SUPPRESS}
    common.add_argument("--socket", help="daemon socket (default $SCORBOT_SOCKET, else the standard places)", **kw)
    common.add_argument("--json", action="store_true", help="one JSON envelope {ok, code, message, data} on stdout",
                        **kw)
    common.add_argument("--timeout", type=positive_seconds, help="seconds to wait for each reply (default 10)",
                        **(kw or {"default": 10.0}))
    return common


def build_parser() -> argparse.ArgumentParser:
    common = _common_options(defaults=False)
    p = _Parser(prog="scorbotctl", parents=[_common_options(defaults=True)],
                description="Operate scorbotd (see docs/operations.md).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name, text in (("status", "state, pose, faults, loop timing"), ("start", "power on and hold the pose"),
                       ("stop", "controlled stop (from ENABLED: power off)"), ("reset", "clear latched faults"),
                       ("estop", "emergency stop now")):
        sub.add_parser(name, parents=[common], help=text)
    runs = sub.add_parser("runs", parents=[common], help="list recorded runs (--prune: delete old ones)")
    runs.add_argument("--prune", action="store_true", help="delete all runs but the newest --keep "
                      "(never the one being recorded)")
    runs.add_argument("--keep", type=bounded_int(1, 10000), default=20, help="runs --prune keeps (default 20)")
    home = sub.add_parser("home", parents=[common], help="home every joint on its switch")
    home.add_argument("--wait", action="store_true", help="wait until homing ends")
    run = sub.add_parser("run", parents=[common], help="track a trajectory")
    run.add_argument("trajectory", help="a shipped name (paper) or a YAML file")
    run.add_argument("--controller", choices=protocol.CONTROLLERS, default="dhp")
    run.add_argument("--wait", action="store_true", help="wait for the end; print the indices beside Table 1")
    com = sub.add_parser("commission", parents=[common],
                         help="measure the motor directions with small pulses (from DISABLED, before homing)")
    com.add_argument("--joint", type=int, choices=(1, 2, 3), help="only this joint (default: 1, 2, 3)")
    com.add_argument("--write", metavar="FILE", help="write the inferred directions into this deployment file")
    watch = sub.add_parser("watch", parents=[common], help="live status until Ctrl-C")
    watch.add_argument("--interval", type=positive_seconds, default=0.25, help="seconds between updates")
    watch.add_argument("--count", type=bounded_int(1, 10**9), default=None, help="stop after this many updates")
    rep = sub.add_parser("report", parents=[common], help="indices and figures of a recorded run")
    rep.add_argument("run", help="a run directory, or a run's name from scorbotctl runs")
    rep.add_argument("--out", help="folder for the figures")
    sim = sub.add_parser("simulate", parents=[common], help="run a scenario offline (no daemon)")
    sim.add_argument("--scenario", default="paper", help="a shipped trajectory name or a YAML file")
    sim.add_argument("--controller", choices=protocol.CONTROLLERS, default="dhp")
    sim.add_argument("--seed", type=bounded_int(0, 2**32 - 1), default=0, help="0 .. 2^32-1 (numpy's range)")
    sim.add_argument("--realism", action="store_true", help="sensor noise, estimated velocity, delay, wrong model")
    sim.add_argument("--plant", default=None,   # checked by daemon.simulate (no numba import at parse time)
                     help="the simulated arm's plant: nominal, h1 or rigid-body (controller/plants.py; default: "
                          "the deployment's loopback sim.plant, else nominal); the controllers keep their model")
    sim.add_argument("--report", help="folder for the run and its figures")
    sim.add_argument("--config", help="deployment file for the arm and controllers (default: loopback)")
    cmp_ = sub.add_parser("compare", parents=[common], help="several controllers over seeds, one report (offline)")
    cmp_.add_argument("--scenario", default="paper", help="a shipped trajectory name or a YAML file")
    cmp_.add_argument("--controllers", default="pd,mnn,dhp", help="comma list (default pd,mnn,dhp)")
    cmp_.add_argument("--seeds", default="0", help="N, A-B or a comma list (default 0); Figs. 15-16 show "
                                                   "the median and the range")
    cmp_.add_argument("--realism", action="store_true", help="sensor noise, estimated velocity, delay, wrong model")
    cmp_.add_argument("--plant", default=None, help="the simulated arm's plant, as for simulate --plant")
    cmp_.add_argument("--report", help="folder for the report (a new subfolder per report, and index.html)")
    cmp_.add_argument("--config", help="deployment file for the arm and controllers (default: loopback)")
    exp = sub.add_parser("export", parents=[common], help="a run's telemetry as MCAP (Foxglove) or CSV")
    exp.add_argument("run", help="a run directory, or a run's name from scorbotctl runs")
    exp.add_argument("--format", choices=("mcap", "csv"), default="mcap")
    exp.add_argument("--out", help="file to write (default RUN-NAME.mcap or .csv here)")
    exp.add_argument("--force", action="store_true", help="replace the file if it exists")
    swp = sub.add_parser("sweep", parents=[common], help="a parameter sweep on dask (offline; resumable)")
    swp.add_argument("spec", help="sweep spec YAML (see config/sweeps/ and docs/controllers.md)")
    swp.add_argument("--out", required=True, help="folder for points.parquet, points.csv and the figures")
    swp.add_argument("--workers", type=int, default=2,
                     help="worker processes of the local cluster (default 2; 0: run in this process)")
    swp.add_argument("--scheduler", help="use a running dask scheduler, tcp://HOST:PORT, instead")
    return p


COMMANDS: dict[str, Callable[[Ctl], Outcome]] = {
    "status": Ctl.status, "start": Ctl.simple, "stop": Ctl.stop_now, "reset": Ctl.simple, "estop": Ctl.stop_now,
    "home": Ctl.simple, "run": Ctl.run, "watch": Ctl.watch, "runs": Ctl.runs, "report": Ctl.report,
    "simulate": Ctl.simulate, "commission": Ctl.commission, "compare": Ctl.compare,
    "sweep": Ctl.sweep, "export": Ctl.export,
}


def show(outcome: Outcome, *, as_json: bool, command: str, out: TextIO, err: TextIO) -> int:
    """Print an outcome (the envelope with --json, else text or the error) and return its exit code."""
    if as_json and not outcome.streamed:
        print(json.dumps(protocol.plain_json(outcome.envelope()), indent=2), file=out)
    elif outcome.streamed:
        pass
    elif outcome.ok:
        print(outcome.text or outcome.message or "ok", file=out)
    elif outcome.code == USAGE:
        print(f"scorbotctl: error: {outcome.message}", file=err)
    else:
        if outcome.text:
            print(outcome.text, file=out)
        print(f"scorbotctl: {command} {outcome.code}: {outcome.message}", file=err)
    return exit_code(outcome.code)


def main(argv: Sequence[str] | None = None, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out, err = out or sys.stdout, err or sys.stderr
    argv = list(sys.argv[1:] if argv is None else argv)
    as_json = "--json" in argv
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        return show(Outcome.error(USAGE, str(exc)), as_json=as_json, command="", out=out, err=err)
    except SystemExit as exc:                 # --help has printed its text
        return EXIT_OK if exc.code == 0 else EXIT_USAGE
    ctl = Ctl(args, out, err, argv)
    try:
        outcome = COMMANDS[args.command](ctl)
    except DaemonUnreachable as exc:
        outcome = Outcome.error(UNREACHABLE, str(exc))
    except KeyboardInterrupt:
        outcome = Outcome.error(INTERRUPTED, f"{args.command} interrupted (the daemon carries on; scorbotctl "
                                "stop to stop)")
    except BrokenPipeError:
        # The reader went away (`scorbotctl status | head`): not an error of ours.  Point stdout
        # at /dev/null so the interpreter's final flush does not raise again.
        if out is sys.stdout:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    finally:
        ctl.close()
    try:
        return show(outcome, as_json=args.json, command=args.command, out=out, err=err)
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
