"""scorbotctl: the operator's command line, a client of scorbotd's socket (docs/operations.md).

Exit codes: 0 done; 1 refused or failed (the message says why and what to do); 2 the daemon is
unreachable, or bad usage (unknown option, unreadable trajectory file).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import time
from dataclasses import dataclass
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from config.loader import client_socket_path, is_trajectory_name, trajectory_path
from config.schema import ConfigError
from controller.arm import Geometry
from controller.indices import format_comparison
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

    def emit(self, data: Any, text: str) -> None:
        print(json.dumps(data, indent=2) if self.args.json else text, file=self.out)

    def finish(self, reply: Reply, text: str | None = None) -> int:
        """Print a reply and map it to an exit code."""
        if self.args.json:
            print(json.dumps({"ok": reply.ok, "code": reply.code, "message": reply.message, "data": reply.data},
                             indent=2), file=self.out)
        elif reply.ok:
            print(text or reply.message or "ok", file=self.out)
        else:
            print(f"scorbotctl: {self.args.command} {reply.code}: {reply.message}", file=self.err)
        if reply.ok:
            return EXIT_OK
        return EXIT_USAGE if reply.code in (protocol.BAD_REQUEST, protocol.BAD_JSON, protocol.UNKNOWN_COMMAND,
                                            protocol.UNSUPPORTED_VERSION, protocol.TOO_LARGE) else EXIT_REFUSED

    def status(self) -> int:
        reply = self.client.request("status")
        return self.finish(reply, cli_format.format_status(reply.data or {}) if reply.ok else None)

    def simple(self) -> int:
        reply = self.client.request(self.args.command)
        if not reply.ok or not getattr(self.args, "wait", False):
            return self.finish(reply)
        if not self.args.json:
            print(reply.message or "ok", file=self.out)
        final = self.wait_idle(reply_before=(self.client.request("status").data or {}).get("last_result"))
        if final.get("state") in ("FAULT", "ESTOP") or not all(final.get("homed") or [False]):
            print(f"scorbotctl: home did not complete: {cli_format.format_status(final)}", file=self.err)
            return EXIT_REFUSED
        self.emit(final, "homed")
        return EXIT_OK

    def stop_now(self) -> int:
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
        return self.finish(Reply(answer.ok, protocol.OK if answer.ok else protocol.REFUSED, answer.message, data))

    def run(self) -> int:
        spec_: Any = self.args.trajectory
        try:
            if not is_trajectory_name(spec_):
                from config.files import read_yaml

                # The daemon takes only shipped names or content (it opens no file a client names,
                # and may not see the operator's files anyway): send the file's content.
                spec_ = read_yaml(trajectory_path(spec_))
        except ConfigError as exc:
            print(f"scorbotctl: run: {exc}", file=self.err)
            return EXIT_USAGE
        before = (self.client.request("status").data or {}).get("last_result")
        reply = self.client.request("run", {"trajectory": spec_, "controller": self.args.controller})
        if not reply.ok or not self.args.wait:
            return self.finish(reply)
        final = self.wait_final(self.wait_idle(reply_before=before), run_dir=reply.data.get("run_dir"))
        result = final.get("last_result") or {}
        self.emit(result, cli_format.format_result(result) if result else cli_format.format_status(final))
        if result and not result.get("final"):
            tel = final.get("telemetry") or {}
            print(f"scorbotctl: run: the run ended ({result.get('end_reason')}) but its result is not final after "
                  f"{FINAL_WAIT_S:g} s: the telemetry writer has not computed it "
                  f"({cli_format.format_telemetry(tel) if tel else 'no telemetry status'})", file=self.err)
            return EXIT_REFUSED
        problem = telemetry_problem(result)
        if problem:
            print(f"scorbotctl: run: {problem}", file=self.err)
            return EXIT_REFUSED
        return EXIT_OK if result.get("end_reason") == "finished" else EXIT_REFUSED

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

    def commission(self) -> int:
        """Pulse the joints, print the report; with --write record the inferred directions."""
        before = (self.client.request("status").data or {}).get("commission")
        args = {"joint": self.args.joint} if self.args.joint is not None else {}
        reply = self.client.request("commission", args)
        if not reply.ok:
            return self.finish(reply)
        if not self.args.json:
            print(reply.message or "commissioning", file=self.out)
        report = self._wait_commission(before)
        code = EXIT_OK if report.get("ok") else EXIT_REFUSED
        written: dict[str, Any] | None = None
        if self.args.write and report.get("ok"):
            written, text = self._write_directions(report)
            if written is None:
                print(text, file=self.err)
                code = EXIT_USAGE
        if self.args.json:
            print(json.dumps({"ok": code == EXIT_OK, "report": report, "written": written}, indent=2), file=self.out)
        else:
            print(cli_format.format_commission(report), file=self.out)
            if written is not None:
                print(written["message"], file=self.out)
            elif self.args.write and not report.get("ok"):
                print(f"scorbotctl: commission: nothing written to {self.args.write}: the commissioning did not "
                      "end with every joint plausible", file=self.err)
        return code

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
            return None, f"scorbotctl: commission --write: {exc}"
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
        seen, started, shown = False, time.monotonic(), -1.0
        tty = self.err.isatty()
        while True:
            status = self.client.request("status").data or {}
            run = status.get("run")
            if run:
                seen = True
                fraction = max(shown, float(run.get("progress") or 0.0))   # the stop phase reads 0
                if tty or fraction >= shown + 0.1:                        # a log gets a line per 10 %
                    label = f"{run.get('trajectory')}/{run.get('controller')}"
                    print(("\r" if tty else "") + cli_format.progress_bar(fraction, label), end="" if tty else "\n",
                          file=self.err, flush=True)
                    shown = fraction
            busy = bool(run) or status.get("state") in BUSY_STATES
            changed = status.get("last_result") != reply_before
            if not busy and (seen or changed or time.monotonic() - started > 1.0):
                if seen and tty:
                    print(file=self.err)
                return status
            time.sleep(POLL_S)

    def watch(self) -> int:
        n = 0
        try:
            while self.args.count is None or n < self.args.count:
                status = self.client.request("status").data or {}
                line = json.dumps(status) if self.args.json else cli_format.format_watch_line(status)
                print(line, file=self.out, flush=True)
                n += 1
                time.sleep(self.args.interval)
        except KeyboardInterrupt:
            pass
        return EXIT_OK

    def runs(self) -> int:
        reply = self.client.request("runs")
        return self.finish(reply, cli_format.format_runs((reply.data or {}).get("runs", [])) if reply.ok else None)

    def run_path(self) -> Path | None:
        """``args.run`` as a run directory: a folder here, else a run the daemon lists by that name
        or path (None, with the message printed, if neither)."""
        path = Path(self.args.run)
        if path.is_dir():
            return path
        if os.sep in self.args.run or path.exists():      # a path, not a run's name: no daemon to ask
            print(f"scorbotctl: {self.args.command}: {self.args.run!r} is not a run directory", file=self.err)
            return None
        runs = (self.client.request("runs").data or {}).get("runs", [])
        match = [r for r in runs if self.args.run in (r.get("name"), r.get("path"))]
        if not match:
            print(f"scorbotctl: {self.args.command}: no run directory {self.args.run!r} here or in the daemon's runs "
                  "(see scorbotctl runs)", file=self.err)
            return None
        return Path(match[-1]["path"])

    def export(self) -> int:
        from daemon import telemetry
        from research.export import ExportError, export

        path = self.run_path()
        if path is None:
            return EXIT_USAGE
        target = Path(self.args.out or f"{path.name}.{self.args.format}")
        try:
            run = telemetry.load_run(path)
            written = export(run, target, self.args.format, overwrite=self.args.force)
        except ExportError as exc:
            print(f"scorbotctl: export: {exc}", file=self.err)
            return EXIT_USAGE
        except (ImportError, OSError, ValueError) as exc:        # ValueError: TelemetryError
            print(f"scorbotctl: export: {exc}", file=self.err)
            return EXIT_REFUSED
        self.emit({"run_dir": str(path), "format": self.args.format, "file": str(written),
                   "records": int(len(run.data["t_s"]))},
                  f"{len(run.data['t_s'])} records of {path.name} written to {written}")
        return EXIT_OK

    def report(self) -> int:
        from daemon import telemetry

        path = self.run_path()
        if path is None:
            return EXIT_USAGE
        try:
            run = telemetry.load_run(path)
            indices = telemetry.run_indices(run)
        except ValueError as exc:                 # TelemetryError, or no trajectory phase
            print(f"scorbotctl: report: {exc}", file=self.err)
            return EXIT_REFUSED
        text = format_comparison(indices, str(run.header.get("controller", "")))
        if run.result is None:
            note: str | None = ("unfinished: no result.json (still recording, or its daemon has not "
                                "restarted since it died)")
        else:
            note = cut_short_note(run.result) or telemetry_problem(run.result)
        if note:
            text = f"{path.name}: {note}\n{text}"
        data: dict[str, Any] = {"run_dir": str(path), "indices": indices.as_dict(), "note": note}
        if self.args.out:
            from daemon.report_index import publish_report, report_name

            controller = str(run.header.get("controller", "run"))
            context = _run_context(run.header)
            try:
                folder, written = publish_report(
                    Path(self.args.out), report_name([controller], realism=context.realism, seeds=context.seeds,
                                                     plant=context.plant),
                    {controller: _Recorded(run.data, indices)}, geometry=_run_geometry(run.header),
                    title=f"{path.name} ({note})" if note else path.name, command=self.command_line, context=context)
            except (ImportError, OSError, ValueError) as exc:
                print(f"scorbotctl: report: {exc}", file=self.err)
                return EXIT_REFUSED
            text += f"\n{len(written)} files written to {folder} (all reports: {folder.parent / 'index.html'})"
            data["report_dir"] = str(folder)
        self.emit(data, text)
        return EXIT_OK

    def simulate(self) -> int:
        from config.loader import load_service_config, load_trajectory
        from daemon.simulate import deployment_plant, run_scenario

        try:
            cfg = load_service_config(self.args.config)
            traj = load_trajectory(self.args.scenario, arm=cfg.arm)
            plant = deployment_plant(cfg.driver, cfg.driver_options, self.args.plant)
        except (ConfigError, ValueError) as exc:
            print(f"scorbotctl: simulate: {exc}", file=self.err)
            return EXIT_USAGE
        settings = simulation_settings(realism=self.args.realism, seed=self.args.seed, plant=plant.name)
        result = run_scenario(traj, self.args.controller, arm=cfg.arm, controllers=cfg.controllers,
                              seed=self.args.seed, realism=self.args.realism, plant=plant,
                              run_root=Path(self.args.report) / "runs" if self.args.report else None,
                              config_snapshot={**cfg.snapshot(), "simulate": settings})
        folder = None
        if self.args.report:
            from daemon.report import ReportContext
            from daemon.report_index import publish_report, report_name

            context = ReportContext(realism=self.args.realism, seeds=(self.args.seed,), plant=_shown(plant.name))
            try:
                folder, _ = publish_report(
                    Path(self.args.report), report_name([self.args.controller], realism=self.args.realism,
                                                        seeds=(self.args.seed,), plant=_shown(plant.name)),
                    {self.args.controller: result}, geometry=cfg.arm.geometry,
                    title=f"simulated {self.args.scenario}", command=self.command_line, context=context)
            except (ImportError, OSError, ValueError) as exc:
                print(f"scorbotctl: simulate: {exc}", file=self.err)
                return EXIT_REFUSED
        if self.args.json:
            doc = {"scenario": self.args.scenario, "controller": self.args.controller, "seed": self.args.seed,
                   "plant": plant.name, "steps": result.steps, "sim_time_s": result.sim_time_s,
                   "wall_s": result.wall_s, "metrics": cli_format.metrics_json(result.indices)}
            print(json.dumps({**doc, "report_dir": str(folder)} if folder else doc), file=self.out)
        else:
            print(f"simulated {self.args.scenario} with {self.args.controller} on the {plant.name} plant: "
                  f"{result.steps} steps, "
                  f"{result.sim_time_s:.2f} s simulated in {result.wall_s:.2f} s", file=self.out)
            print(format_comparison(result.indices, self.args.controller), file=self.out)
            if folder:
                print(f"report in {folder} (all reports: {folder.parent / 'index.html'})", file=self.out)
        return EXIT_OK

    def compare(self) -> int:
        from config.loader import load_service_config, load_trajectory
        from daemon.simulate import ScenarioError, deployment_plant
        from research.compare import CompareUsageError, parse_controllers, parse_seeds, run_comparison

        try:
            names = parse_controllers(self.args.controllers)
            seeds = parse_seeds(self.args.seeds)
            cfg = load_service_config(self.args.config)
            traj = load_trajectory(self.args.scenario, arm=cfg.arm)
            plant = deployment_plant(cfg.driver, cfg.driver_options, self.args.plant)
        except (CompareUsageError, ConfigError, ValueError) as exc:
            print(f"scorbotctl: compare: {exc}", file=self.err)
            return EXIT_USAGE
        tty = self.err.isatty()

        def progress(done: int, total: int, label: str) -> None:
            print(("\r" if tty else "") + cli_format.progress_bar(done / total, f"compare {done}/{total} {label:<14}"),
                  end="" if tty and done < total else "\n", file=self.err, flush=True)

        try:
            comparison = run_comparison(traj, names, seeds, arm=cfg.arm, controllers_config=cfg.controllers,
                                        realism=self.args.realism, progress=progress, plant=plant)
        except ScenarioError as exc:
            print(f"scorbotctl: compare: {exc}", file=self.err)
            return EXIT_REFUSED
        folder = None
        if self.args.report:
            from daemon.report import ReportContext
            from daemon.report_index import publish_report, report_name

            context = ReportContext(realism=self.args.realism, seeds=seeds, plant=_shown(plant.name))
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
                print(f"scorbotctl: compare: {exc}", file=self.err)
                return EXIT_REFUSED
        from daemon.report_tables import indices_markdown, write_indices_json

        doc = {"scenario": self.args.scenario, "controllers": list(names), "seeds": list(seeds),
               "realism": self.args.realism, "plant": plant.name, "wall_s": comparison.wall_s,
               "report_dir": str(folder) if folder else None,
               "indices": {n: {"median": s.median().as_dict(), "min": s.minimum().as_dict(),
                               "max": s.maximum().as_dict(),
                               "seeds": {str(k): qi.as_dict() for k, qi in zip(s.seeds, s.per_seed)}}
                           for n, s in comparison.summaries.items()}}
        text = indices_markdown(comparison.summaries, title=f"{', '.join(names)} on {self.args.scenario}, "
                                f"{'realism' if self.args.realism else 'nominal'}, {plant.name} plant, {len(seeds)} seed(s)")
        if folder:
            text += f"\nreport in {folder} (all reports: {folder.parent / 'index.html'})"
        self.emit(doc, text)
        return EXIT_OK


    def sweep(self) -> int:
        from research.sweep import SweepError, run_sweep
        from research.sweep_spec import load_spec

        try:
            spec = load_spec(self.args.spec)
        except ConfigError as exc:
            print(f"scorbotctl: sweep: {exc}", file=self.err)
            return EXIT_USAGE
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
        except (SweepError, ImportError, OSError) as exc:
            print(f"\nscorbotctl: sweep: {exc}", file=self.err)
            return EXIT_USAGE if isinstance(exc, SweepError) else EXIT_REFUSED
        except KeyboardInterrupt:
            print(f"\nscorbotctl: sweep interrupted; the finished points are in {out}: run the same command "
                  "again to resume", file=self.err)
            return EXIT_REFUSED
        doc = {"out": str(out), "points": outcome.total, "skipped": outcome.skipped, "ran": outcome.ran,
               "failed": outcome.failed, "wall_s": outcome.wall_s, "figures": [str(f) for f in outcome.figures]}
        text = (f"sweep {spec.source}: {outcome.total} points, {outcome.skipped} already done, {outcome.ran} run now"
                f" ({outcome.failed} failed) in {outcome.wall_s:.1f} s; results in {out}/points.parquet and "
                f"points.csv" + (f", {len(outcome.figures)} summary figure(s)" if outcome.figures else ""))
        self.emit(doc, text)
        return EXIT_OK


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
    (offline runs do), and its seed."""
    from daemon.report import ReportContext

    sim = (header.get("config") or {}).get("simulate") or {}
    realism = sim.get("realism") if isinstance(sim.get("realism"), bool) else None
    plant = _shown(sim.get("plant")) if isinstance(sim.get("plant"), str) else None
    seed = header.get("seed")
    return ReportContext(realism=realism, seeds=(seed,) if isinstance(seed, int) else (), plant=plant)


def _run_geometry(header: dict[str, Any]) -> Geometry:
    """The arm geometry recorded in a run's header (the config snapshot), else the default."""
    from config.schema import build

    arm = (header.get("config") or {}).get("arm") or {}
    try:
        return build(Geometry, arm.get("geometry"), source="run header")
    except ConfigError:
        return Geometry()


# --------------------------------------------------------------------------- argument parsing

def positive_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0 (nan, inf, 0 and negatives are usage errors)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a finite number of seconds greater than 0")
    return value


def _common_options(defaults: bool) -> argparse.ArgumentParser:
    """--socket, --json, --timeout, accepted before and after the command.  The copy on the
    subcommands suppresses its defaults so that it never overwrites a value given before."""
    common = argparse.ArgumentParser(add_help=False)
    kw: dict[str, Any] = {} if defaults else {"default": argparse.SUPPRESS}
    common.add_argument("--socket", help="daemon socket (default $SCORBOT_SOCKET, else the standard places)", **kw)
    common.add_argument("--json", action="store_true", help="machine-readable output", **kw)
    common.add_argument("--timeout", type=positive_seconds, help="seconds to wait for each reply (default 10)",
                        **(kw or {"default": 10.0}))
    return common


def build_parser() -> argparse.ArgumentParser:
    common = _common_options(defaults=False)
    p = argparse.ArgumentParser(prog="scorbotctl", parents=[_common_options(defaults=True)],
                                description="Operate scorbotd (see docs/operations.md).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, text in (("status", "state, pose, faults, loop timing"), ("start", "power on and hold the pose"),
                       ("stop", "controlled stop (from ENABLED: power off)"), ("reset", "clear latched faults"),
                       ("estop", "emergency stop now"), ("runs", "list recorded runs")):
        sub.add_parser(name, parents=[common], help=text)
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
    watch.add_argument("--count", type=int, default=None, help="stop after this many updates")
    rep = sub.add_parser("report", parents=[common], help="indices and figures of a recorded run")
    rep.add_argument("run", help="a run directory, or a run's name from scorbotctl runs")
    rep.add_argument("--out", help="folder for the figures")
    sim = sub.add_parser("simulate", parents=[common], help="run a scenario offline (no daemon)")
    sim.add_argument("--scenario", default="paper", help="a shipped trajectory name or a YAML file")
    sim.add_argument("--controller", choices=protocol.CONTROLLERS, default="dhp")
    sim.add_argument("--seed", type=int, default=0)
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


COMMANDS: dict[str, Callable[[Ctl], int]] = {
    "status": Ctl.status, "start": Ctl.simple, "stop": Ctl.stop_now, "reset": Ctl.simple, "estop": Ctl.stop_now,
    "home": Ctl.simple, "run": Ctl.run, "watch": Ctl.watch, "runs": Ctl.runs, "report": Ctl.report,
    "simulate": Ctl.simulate, "commission": Ctl.commission, "compare": Ctl.compare,
    "sweep": Ctl.sweep, "export": Ctl.export,
}


def main(argv: Sequence[str] | None = None, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out, err = out or sys.stdout, err or sys.stderr
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:                 # argparse has printed the usage error
        return EXIT_OK if exc.code == 0 else EXIT_USAGE
    ctl = Ctl(args, out, err, argv)
    try:
        return COMMANDS[args.command](ctl)
    except DaemonUnreachable as exc:
        print(f"scorbotctl: {exc}", file=err)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"\nscorbotctl: {args.command} interrupted (the daemon carries on; scorbotctl stop to stop)", file=err)
        return EXIT_REFUSED
    except BrokenPipeError:
        # The reader went away (`scorbotctl status | head`): not an error of ours.  Point stdout
        # at /dev/null so the interpreter's final flush does not raise again.
        if out is sys.stdout:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    finally:
        ctl.close()


if __name__ == "__main__":
    sys.exit(main())
