"""JSON that every parser reads: a figure that could not be computed (NaN, infinite) is written ``null``.

Python's ``json`` writes bare ``NaN`` and ``Infinity`` by default, which strict parsers (``jq``,
JavaScript's ``JSON.parse``) refuse.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, through mappings, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and not isinstance(value, (str, bytes)):
        return finite_or_none(value.item())  # a numpy scalar
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of ``value`` with non-finite floats as ``null`` (strict JSON, ``allow_nan=False``)."""
    return json.dumps(finite_or_none(value), allow_nan=False, **kwargs)


__all__ = ["dumps", "finite_or_none"]
