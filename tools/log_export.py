"""`agv log export FILE --out DIR`: one CSV per channel of an MCAP log (hil/mcap_log.py).

Columns come from the channel's JSON schema: `log_time_ns`, `publish_time_ns`, then every property,
nested objects flattened with dots (`pose.position.x`); arrays and objects without declared properties
are written as JSON text; keys a message has beyond its schema go into `extra` as JSON. A file is named
after its topic (`/agv1/can` -> `agv1_can.csv`).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader


def schema_columns(schema: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted column names of a JSON schema's properties, depth first in declaration order."""
    columns: list[str] = []
    for name, sub in schema.get("properties", {}).items():
        if isinstance(sub, dict) and sub.get("type") == "object" and sub.get("properties"):
            columns += schema_columns(sub, f"{prefix}{name}.")
        else:
            columns.append(f"{prefix}{name}")
    return columns


def _flatten(message: dict[str, Any], columns: set[str], prefix: str = "",
             out: dict[str, Any] | None = None, extra: dict[str, Any] | None = None) -> tuple[dict[str, Any],
                                                                                              dict[str, Any]]:
    out = {} if out is None else out
    extra = {} if extra is None else extra
    for key, value in message.items():
        name = f"{prefix}{key}"
        if name in columns:
            out[name] = json.dumps(value, separators=(",", ":")) if isinstance(value, dict | list) else value
        elif isinstance(value, dict) and any(c.startswith(name + ".") for c in columns):
            _flatten(value, columns, name + ".", out, extra)
        else:
            extra[name] = value
    return out, extra


def csv_name(topic: str) -> str:
    return topic.strip("/").replace("/", "_") + ".csv"


def export_csv(mcap_path: Path, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[int, tuple[IO[str], Any, list[str], set[str]]] = {}
    written: list[Path] = []
    try:
        with mcap_path.open("rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                entry = files.get(channel.id)
                if entry is None:
                    parsed = json.loads(schema.data) if schema is not None and schema.data else {}
                    columns = schema_columns(parsed)
                    path = out_dir / csv_name(channel.topic)
                    handle = path.open("w", newline="", encoding="utf-8")
                    writer = csv.writer(handle)
                    writer.writerow(["log_time_ns", "publish_time_ns", *columns, "extra"])
                    entry = files[channel.id] = (handle, writer, columns, set(columns))
                    written.append(path)
                _, writer, columns, column_set = entry
                values, extra = _flatten(json.loads(message.data), column_set)
                writer.writerow([message.log_time, message.publish_time, *(values.get(c, "") for c in columns),
                                 json.dumps(extra, separators=(",", ":")) if extra else ""])
    finally:
        for open_file, *_ in files.values():
            open_file.close()
    return written
