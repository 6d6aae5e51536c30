"""A helper process that draws some of a report's figures (:func:`daemon.report.write_report`).

Run as ``python -m daemon.report_worker``: reads one pickle from stdin, ``(out_dir, jobs)`` with
``jobs`` a list of :data:`daemon.report.FigureJob`, draws each into ``out_dir`` and writes one
pickle to stdout: ``("ok", [paths])``, or ``("error", exception)`` for the first that failed.
A plain subprocess rather than a multiprocessing pool: a pool's workers re-import the caller's
``__main__`` (a user's script, a notebook), and a forked one would inherit the locks of the
caller's threads.
"""
from __future__ import annotations

import pickle
import sys


def main() -> int:
    out_dir, jobs = pickle.load(sys.stdin.buffer)
    from daemon.report import draw_figure

    try:
        result: tuple[str, object] = ("ok", [draw_figure(out_dir, *job) for job in jobs])
    except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
        result = ("error", exc)
    try:
        payload = pickle.dumps(result)
    except Exception as exc:  # noqa: BLE001 - an exception that does not pickle: its text does
        payload = pickle.dumps(("error", RuntimeError(f"{type(result[1]).__name__}: {result[1]} ({exc})")))
    sys.stdout.buffer.write(payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
