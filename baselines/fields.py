"""Checks of the hyperparameter dataclasses (``SACConfig``, ``PPOConfig``, ``VariBADConfig``, ``HyperXConfig``):
each field's type and range by its annotation, so one function serves every learner's settings."""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

__all__ = ["check_fields"]

#: Integer hyperparameters that may be 0 (every other integer counts something and must be >= 1).
_MAY_BE_ZERO = ("eval_every", "warmup_iterations")
_CELLS = ("lstm", "gru", None)


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_fields(config: Any) -> Any:
    """``config`` (a dataclass of hyperparameters) if every field has its type and range, else a ``ValueError``
    naming the field: integers count something (>= 1; a few may be 0), numbers are finite and >= 0, layer widths
    >= 1, switches are booleans, the cell is a known one. Called by each hyperparameter dataclass's
    ``__post_init__``, so a hand-edited ``config.json`` fails when it is read, not mid-run."""
    for field in dataclasses.fields(config):
        name, value, kind = field.name, getattr(config, field.name), str(field.type)
        if kind == "int":
            ok = _is_int(value) and value >= (0 if name in _MAY_BE_ZERO else 1)
            allowed = "an integer >= " + ("0" if name in _MAY_BE_ZERO else "1")
        elif kind == "int | None":
            ok, allowed = value is None or (_is_int(value) and value >= 1), "an integer >= 1 or None"
        elif kind == "float":
            ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) and value >= 0
            allowed = "a finite number >= 0"
        elif kind == "tuple[int, ...]":
            ok = isinstance(value, tuple) and bool(value) and all(_is_int(v) and v >= 1 for v in value)
            allowed = "a non-empty tuple of integers >= 1"
        elif kind == "bool":
            ok, allowed = isinstance(value, bool), "true or false"
        elif name == "cell":
            ok, allowed = value in _CELLS, "lstm, gru or None"
        else:
            raise TypeError(f"{type(config).__name__}.{name}: no check for a field of type {kind}")
        if not ok:
            raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return config
