"""Plain-JSON conversion shared by the reports that stages write (pose.json, balance)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from humanoid_pose._files import replace_atomically


def finite_or_none(value: float) -> float | None:
    """``float(value)``, or None for NaN and infinities (strict JSON has neither)."""
    return float(value) if np.isfinite(value) else None


def jsonable(obj: Any) -> Any:
    """A copy of ``obj`` made of JSON types only.

    NumPy scalars and arrays become Python numbers and lists, NaN and infinities
    None, mappings dicts with string keys, tuples lists; anything else its ``str``.
    """
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    if isinstance(obj, float | np.floating):
        return finite_or_none(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    return str(obj)


def write_json_atomic(path: str | Path, doc: Any) -> Path:
    """Write ``jsonable(doc)`` as strict JSON, through a temporary file and a rename,
    so a reader never sees a half-written file."""
    path = Path(path)
    text = json.dumps(jsonable(doc), indent=2, allow_nan=False)
    with replace_atomically(path) as tmp:  # A link at path is replaced, not followed.
        tmp.write_text(text, encoding="utf-8")
    return path


def field_path(loc: tuple[Any, ...]) -> str:
    """A location in a JSON document as a message names it: ``a.b[0].c`` (pydantic's
    error locations: keys, list positions, its ``[key]`` marker for a dict key)."""
    out = ""
    for part in loc:
        if part == "[key]":
            continue
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "the document"
