"""``scorbotctl export RUN --format mcap|csv``: a run directory's telemetry for the usual tools.

MCAP (the ``mcap`` library; opens in Foxglove, ``mcap cat``, the ROS tools): one channel per
group of fields (:data:`CHANNEL_GROUPS`), JSON messages with a JSON Schema per channel, one
message per cycle per channel.  Each message carries ``t_s`` (the loop time [s], as recorded);
its log time is the run's start time (``header.json``) plus ``t_s`` minus the first record's, in
nanoseconds.  A vector field is a JSON array (joints 1, 2, 3 in order).  Non-finite floats,
which JSON has no numbers for, are the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``.  The
run's header and result are the file's metadata records ``scorbot.header`` and
``scorbot.result`` (JSON text).  Floats are written in shortest round-trip form, so
:func:`read_mcap` gives back exactly the recorded values.

CSV: one row per cycle, a column per scalar and per vector element (``q_1``, ``q_2``, ``q_3``,
``weights_1`` ...), floats in repr form (exact).
"""
from __future__ import annotations

import csv
import datetime as _dt
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daemon.telemetry import Run

#: Channel topic -> the telemetry fields its messages hold (docs/architecture.md, Telemetry).
#: Fields of a run that no group names get a channel of their own (/scorbot/<field>).
CHANNEL_GROUPS: dict[str, tuple[str, ...]] = {
    "/scorbot/loop": ("cycle", "state", "phase", "load", "lateness_s", "exec_s"),
    "/scorbot/joints/measured": ("q", "qd"),
    "/scorbot/joints/reference": ("q_d", "qd_d", "qdd_d"),
    "/scorbot/errors": ("e", "e2", "s"),
    "/scorbot/control": ("u_ctrl", "u", "U_A", "U_PD", "U_S", "U_D"),
    "/scorbot/learning": ("actor_error", "critic_error", "iterations", "weight_norms"),
    "/scorbot/weights": ("weights",),
}
TIME_FIELD = "t_s"
FORMATS = ("mcap", "csv")
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


class ExportError(ValueError):
    """The run cannot be exported as asked (no records, an output file in the way)."""


def channels_of(run: Run) -> dict[str, tuple[str, ...]]:
    """The channels of this run: the groups with the fields it has, then one per other field."""
    fields = [f for f in run.data if f != TIME_FIELD]
    out = {topic: tuple(f for f in group if f in run.data) for topic, group in CHANNEL_GROUPS.items()}
    out = {topic: group for topic, group in out.items() if group}
    named = {f for group in out.values() for f in group}
    out.update({f"/scorbot/{f}": (f,) for f in fields if f not in named})
    return out


def export(run: Run, out_path: Path, fmt: str, *, overwrite: bool = False) -> Path:
    """Write ``run`` to ``out_path`` as ``fmt`` ("mcap" or "csv").

    Raises:
        ExportError: an unknown format, a run without records, or ``out_path`` exists and
            ``overwrite`` is false.
        ImportError: ``mcap`` is not installed (the ``research`` extra).
        OSError: the file cannot be written.
    """
    if fmt not in FORMATS:
        raise ExportError(f"--format {fmt!r}: one of {', '.join(FORMATS)}")
    if TIME_FIELD not in run.data or len(run.data[TIME_FIELD]) == 0:
        raise ExportError(f"{run.path}: the run has no telemetry records to export")
    out_path = Path(out_path)
    if out_path.exists() and not overwrite:
        raise ExportError(f"{out_path} exists; give another --out or --force to replace it")
    tmp = out_path.with_name(f".{out_path.name}.part")
    try:
        if fmt == "mcap":
            write_mcap(run, tmp)
        else:
            write_csv(run, tmp)
        tmp.replace(out_path)                   # a reader never sees half a file
    finally:
        tmp.unlink(missing_ok=True)
    return out_path


# ------------------------------------------------------------------------------ MCAP

def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    return value


def _schema(topic: str, fields: Sequence[str], data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    number = {"type": ["number", "string"], "description": "a float; non-finite as NaN / Infinity / -Infinity"}
    props: dict[str, Any] = {TIME_FIELD: {"type": "number", "description": "loop time of the cycle [s]"}}
    for f in fields:
        arr = data[f]
        kind = arr.dtype.kind
        item = {"type": "boolean"} if kind == "b" else {"type": "integer"} if kind in "iu" else dict(number)
        if arr.ndim == 1:
            props[f] = item
        else:
            width = int(arr.shape[1])
            props[f] = {"type": "array", "items": item, "minItems": width, "maxItems": width}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": topic, "type": "object",
            "properties": props, "required": [TIME_FIELD, *fields], "additionalProperties": False}


def _start_ns(run: Run) -> int:
    """The run's start as Unix nanoseconds (header ``start_time``; its local time if it has no zone)."""
    text = run.header.get("start_time")
    try:
        return int(round(_dt.datetime.fromisoformat(str(text)).timestamp() * 1e9))
    except (TypeError, ValueError):
        return 0                                 # an old header: times relative to the epoch


def write_mcap(run: Run, path: Path) -> Path:
    """The run as MCAP (see the module docstring).  Raises ImportError without ``mcap``."""
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError as exc:
        raise ImportError("scorbotctl export --format mcap needs the mcap library: "
                          "pip install 'scorbot-dhp[research]'") from exc
    data = run.data
    t = np.asarray(data[TIME_FIELD], dtype=float)
    start = _start_ns(run)
    log_ns = [start + int(round((v - t[0]) * 1e9)) for v in t.tolist()]
    columns = {f: np.asarray(a).tolist() for f, a in data.items()}     # Python floats: repr is exact
    with Path(path).open("wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="", library="scorbot-dhp")
        channel_ids = {}
        for topic, fields in channels_of(run).items():
            schema = json.dumps(_schema(topic, fields, data), separators=(",", ":")).encode()
            sid = writer.register_schema(name=topic.strip("/").replace("/", "."), encoding="jsonschema", data=schema)
            channel_ids[topic] = (writer.register_channel(topic=topic, message_encoding="json", schema_id=sid), fields)
        for i, ns in enumerate(log_ns):
            for topic, (cid, fields) in channel_ids.items():
                msg: dict[str, Any] = {TIME_FIELD: columns[TIME_FIELD][i]}
                for f in fields:
                    v = columns[f][i]
                    msg[f] = [_json_value(x) for x in v] if isinstance(v, list) else _json_value(v)
                writer.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=i,
                                   data=json.dumps(msg, separators=(",", ":"), allow_nan=False).encode())
        writer.add_metadata("scorbot.header", {"json": json.dumps(run.header, default=str)})
        writer.add_metadata("scorbot.result", {"json": json.dumps(run.result, default=str)})
        writer.finish()
    return Path(path)


def _from_json(value: Any) -> Any:
    if isinstance(value, str) and value in _NONFINITE:
        return _NONFINITE[value]
    if isinstance(value, list):
        return [_from_json(v) for v in value]
    return value


def read_mcap(path: Path) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """An exported file read back: topic -> field -> array (first axis = message), and the
    metadata records (name -> parsed JSON).  For tests and for scripts without Foxglove."""
    from mcap.reader import make_reader

    topics: dict[str, dict[str, list[Any]]] = {}
    with Path(path).open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        for _schema_, channel, message in reader.iter_messages(log_time_order=False):
            doc = json.loads(message.data)
            cols = topics.setdefault(channel.topic, {})
            for k, v in doc.items():
                cols.setdefault(k, []).append(_from_json(v))
        meta = {m.name: json.loads(m.metadata["json"]) for m in reader.iter_metadata()}
    return {t: {k: np.array(v) for k, v in cols.items()} for t, cols in topics.items()}, meta


# ------------------------------------------------------------------------------ CSV

def csv_columns(data: Mapping[str, np.ndarray]) -> list[tuple[str, str, int | None]]:
    """(column name, field, element index or None) for every column, ``t_s`` first."""
    cols: list[tuple[str, str, int | None]] = []
    for f in (TIME_FIELD, *[k for k in data if k != TIME_FIELD]):
        arr = np.asarray(data[f])
        if arr.ndim == 1:
            cols.append((f, f, None))
        else:
            cols += [(f"{f}_{i + 1}", f, i) for i in range(arr.shape[1])]
    return cols


def write_csv(run: Run, path: Path) -> Path:
    """One row per cycle (see the module docstring)."""
    cols = csv_columns(run.data)
    lists = {f: np.asarray(a).tolist() for f, a in run.data.items()}
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow([c for c, _, _ in cols])
        for i in range(len(lists[TIME_FIELD])):
            row = []
            for _, f, k in cols:
                v = lists[f][i] if k is None else lists[f][i][k]
                row.append(repr(v) if isinstance(v, float) else str(int(v)) if isinstance(v, bool) else str(v))
            writer.writerow(row)
    return Path(path)
