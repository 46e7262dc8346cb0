"""Reads an m7 MCAP log with the reference Python reader (PyPI `mcap`), independently of m7.

Prints one JSON object: schema names per channel, message counts, and whether every m7 raw
payload has the size its schema states and every JSON view parses. Exits non-zero on any
problem. Used by tests/cli.rs; run by hand as `python3 tests/python/check_log.py LOG`.
"""
import json
import re
import sys

from mcap.reader import make_reader


def main(path: str) -> int:
    problems = []
    channels = {}
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            problems.append("no summary section")
        for schema, channel, message in reader.iter_messages():
            name = schema.name if schema else ""
            channels[channel.topic] = name
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "m7-reprc":
                text = schema.data.decode()
                # The last struct line is the payload type; its size is stated there.
                top = text.strip().splitlines()[-1]
                size = int(re.search(r"size=(\d+)", top).group(1))
                if channel.topic.startswith("camera/"):
                    if len(message.data) < size:
                        problems.append(f"{channel.topic}: frame shorter than its header")
                elif len(message.data) != size:
                    problems.append(f"{channel.topic}: {len(message.data)} bytes, schema says {size}")
            elif channel.message_encoding == "json":
                json.loads(message.data)
            else:
                problems.append(f"{channel.topic}: unexpected encoding {channel.message_encoding}")
    schemas = sorted({s.name for s in summary.schemas.values()}) if summary else []
    print(json.dumps({"schemas": schemas, "channels": channels, "counts": counts, "problems": problems}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
