"""NumPy dtypes from the layouts m7 logs carry.

Every m7 channel of a log has the schema encoding ``m7-reprc``: the self-describing layout text
of the Rust payload (``msgs::Message::schema``), e.g.::

    m7_msgs/Range v1
    struct m7_msgs/Header size=16 align=8 { stamp_ns: u64 @0; seq: u32 @8; reserved: u32 @12; }
    struct m7_msgs/Range size=32 align=8 { header: m7_msgs/Header @0; distance: f32 @16; ... }

:func:`dtype` turns it into a structured dtype with the same field names, offsets and item
size (little-endian, as written), so the logged bytes are read as they lie: nested structs
become nested dtypes, ``[f32; 3]`` a ``(3,)`` sub-array, ``[m7_msgs/RobotTruth; 14]`` a
``(14,)`` sub-array of that struct.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["dtype", "SchemaError"]

_SCALARS = {
    "u8": "<u1",
    "u16": "<u2",
    "u32": "<u4",
    "u64": "<u8",
    "i8": "<i1",
    "i16": "<i2",
    "i32": "<i4",
    "i64": "<i8",
    "f32": "<f4",
    "f64": "<f8",
    "bool": "<u1",
}

_STRUCT = re.compile(r"^struct (\S+) size=(\d+) align=(\d+) \{(.*)\}\s*$")
_FIELD = re.compile(r"^\s*(\w+): (.+) @(\d+)\s*$")
_ARRAY = re.compile(r"^\[(.+); (\d+)\]$")


class SchemaError(ValueError):
    """A schema text that is not an m7 layout (or names a type it does not define)."""


def _type(text: str, structs: dict[str, np.dtype], where: str):
    """The dtype (and sub-array shape) of a field's type text."""
    text = text.strip()
    shape: list[int] = []
    m = _ARRAY.match(text)
    while m:
        shape.append(int(m.group(2)))
        text = m.group(1).strip()
        m = _ARRAY.match(text)
    if text in _SCALARS:
        base = np.dtype(_SCALARS[text])
    elif text in structs:
        base = structs[text]
    else:
        raise SchemaError(f"{where}: unknown type {text!r}")
    # [[f32; 8]; 4] is 4 arrays of 8: the outer length first.
    return (base, tuple(shape)) if shape else base


def _fields(body: str) -> list[str]:
    """The field texts of a struct body, split at the `;` outside brackets."""
    parts, depth, cur = [], 0, []
    for ch in body:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == ";" and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return parts


def dtype(schema: str | bytes) -> np.dtype:
    """The structured dtype of an ``m7-reprc`` schema text (the last struct is the message)."""
    if isinstance(schema, (bytes, bytearray, memoryview)):
        schema = bytes(schema).decode("utf-8")
    lines = [l for l in schema.splitlines() if l.strip()]
    if not lines:
        raise SchemaError("empty schema")
    structs: dict[str, np.dtype] = {}
    last = None
    for line in lines[1:]:
        m = _STRUCT.match(line)
        if not m:
            raise SchemaError(f"not a struct line: {line[:80]!r}")
        name, size = m.group(1), int(m.group(2))
        names, formats, offsets = [], [], []
        for part in _fields(m.group(4)):
            if not part.strip():
                continue
            f = _FIELD.match(part)
            if not f:
                raise SchemaError(f"{name}: not a field: {part.strip()!r}")
            names.append(f.group(1))
            formats.append(_type(f.group(2), structs, name))
            offsets.append(int(f.group(3)))
        structs[name] = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": size}
        )
        last = name
    if last is None:
        raise SchemaError(f"no struct in schema {lines[0]!r}")
    return structs[last]
