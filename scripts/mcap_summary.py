#!/usr/bin/env python3
"""What MCAP recordings hold, read with PyPI's mcap (Foxglove's reader), independent of the
recorder that wrote them:

    .deps/mcap-venv/bin/python scripts/mcap_summary.py FILE.mcap [FILE.mcap ...] [--json]

Per channel: topic, schema name, message encoding, message count, first and last log time.
Reads every record from the start (not the summary at the end), so a file whose writer was
killed reads up to its last whole chunk; such a file is listed with `complete: false`.
With several files (a rotated recording) the counts add up.
"""

import json
import struct
import sys

from mcap.exceptions import McapError
from mcap.stream_reader import Channel, Footer, Message, Schema, StreamReader


def summarise(path, channels, schemas):
    complete = False
    messages = 0
    with open(path, "rb") as f:
        try:
            # Chunks are opened as they come, their CRCs checked.
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Schema):
                    schemas[(path, r.id)] = r
                elif isinstance(r, Channel):
                    key = (path, r.id)
                    if key not in channels:
                        schema = schemas.get((path, r.schema_id))
                        channels[key] = {
                            "topic": r.topic,
                            "schema": schema.name if schema else "",
                            "schema_encoding": schema.encoding if schema else "",
                            "encoding": r.message_encoding,
                            "count": 0,
                            "first_ns": None,
                            "last_ns": None,
                        }
                elif isinstance(r, Message):
                    c = channels[(path, r.channel_id)]
                    c["count"] += 1
                    c["first_ns"] = r.log_time if c["first_ns"] is None else min(c["first_ns"], r.log_time)
                    c["last_ns"] = r.log_time if c["last_ns"] is None else max(c["last_ns"], r.log_time)
                    messages += 1
                if isinstance(r, Footer):
                    complete = True
        except (McapError, EOFError, ValueError, struct.error) as e:
            # A file cut short (its writer killed): what came before the cut stands.
            return {"path": path, "complete": False, "messages": messages, "cut": type(e).__name__}
    return {"path": path, "complete": complete, "messages": messages}


def main(argv):
    as_json = "--json" in argv
    paths = [a for a in argv if a != "--json"]
    if not paths:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    channels, schemas, files = {}, {}, []
    for p in paths:
        files.append(summarise(p, channels, schemas))
    topics = {}
    for c in channels.values():
        t = topics.setdefault(c["topic"], {**c, "count": 0})
        t["count"] += c["count"]
        for k, pick in (("first_ns", min), ("last_ns", max)):
            vals = [v for v in (t[k], c[k]) if v is not None]
            t[k] = pick(vals) if vals else None
    if as_json:
        print(json.dumps({"files": files, "topics": topics}, indent=1))
        return 0
    for f in files:
        print(f"{f['path']}: {f['messages']} messages{'' if f['complete'] else ' (cut short)'}")
    print(f"{'topic':32} {'schema':28} {'encoding':9} {'messages':>8} {'seconds':>8}")
    for name in sorted(topics):
        t = topics[name]
        span = (t["last_ns"] - t["first_ns"]) / 1e9 if t["count"] else 0.0
        print(f"{name:32} {t['schema']:28} {t['encoding']:9} {t['count']:>8} {span:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
