"""Plain-JSON conversion shared by every writer of JSON (CLI --json, summary.json, survey.json)."""

from __future__ import annotations

import math
from pathlib import PurePath
from typing import Any


def to_jsonable(v: Any) -> Any:
    """NaN/inf -> None, numpy scalars and arrays -> Python numbers and lists, paths -> str, recursively."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, PurePath):
        return str(v)
    if isinstance(v, dict):
        return {str(k): to_jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [to_jsonable(x) for x in v]
    if hasattr(v, "item") and callable(v.item) and getattr(v, "ndim", 1) == 0:
        return to_jsonable(v.item())
    if hasattr(v, "tolist"):
        return to_jsonable(v.tolist())
    return v
