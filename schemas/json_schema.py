"""JSON Schema (draft 2020-12) of every wire message's envelope, generated from the dataclasses.

``python -m schemas.json_schema [--check] [--out DIR]`` writes ``schemas/json/<Type>.json`` (committed);
``--check`` exits 1 if the committed files are stale. The schema describes the decoded msgpack envelope.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from schemas.messages import MESSAGE_TYPES, SCHEMA_MAJOR, SCHEMA_MINOR, Stamp

JSON_DIR = Path(__file__).with_name("json")


def _props(cls: type) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cls):
        if "kind" in f.metadata:
            out[f.name] = {**f.metadata["kind"].schema(), "description": f.metadata["doc"]}
    return out


def message_schema(cls: type) -> dict[str, Any]:
    """JSON Schema of the envelope carrying one ``cls`` message."""
    body = _props(cls)
    stamp = _props(Stamp)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"omniteleop/schemas/{cls.TYPE}/v{SCHEMA_MAJOR}.{SCHEMA_MINOR}",
        "title": cls.TYPE,
        "description": (cls.__doc__ or "").strip().splitlines()[0],
        "type": "object",
        "required": ["type", "ver", "stamp", "body"],
        "additionalProperties": False,
        "properties": {
            "type": {"const": cls.TYPE},
            "ver": {
                "type": "array",
                "prefixItems": [{"const": SCHEMA_MAJOR}, {"type": "integer", "minimum": 0}],
                "items": False,
                "minItems": 2,
            },
            "stamp": {
                "type": "array",
                "description": "latency stamp: " + ", ".join(stamp),
                "prefixItems": [{**v, "title": k} for k, v in stamp.items()],
                "items": False,
                "minItems": len(stamp),
            },
            "body": {
                "type": "object",
                "required": list(body),
                "additionalProperties": False,
                "properties": body,
            },
        },
    }


def render_all() -> dict[str, str]:
    """File name -> JSON text for every message type (stable formatting)."""
    return {
        f"{name}.json": json.dumps(message_schema(cls), indent=2, sort_keys=False) + "\n"
        for name, cls in MESSAGE_TYPES.items()
    }


def stale_files(directory: Path = JSON_DIR) -> list[str]:
    """Names of files in ``directory`` that are missing or differ from a fresh render."""
    out = []
    for name, text in render_all().items():
        path = directory / name
        if not path.is_file() or path.read_text() != text:
            out.append(name)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m schemas.json_schema", description=__doc__)
    ap.add_argument("--out", type=Path, default=JSON_DIR, help="output directory")
    ap.add_argument("--check", action="store_true", help="only check that the files are fresh")
    args = ap.parse_args(argv)
    if args.check:
        stale = stale_files(args.out)
        for name in stale:
            print(f"stale: {args.out / name}", file=sys.stderr)
        return 1 if stale else 0
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in render_all().items():
        (args.out / name).write_text(text)
        print(args.out / name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
