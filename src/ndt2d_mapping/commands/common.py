"""What the command-line tools share: ``--set`` overrides and strict JSON output."""
from __future__ import annotations

import math

import yaml

from ..errors import ConfigError


def parse_overrides(items):
    """``key=value`` strings (YAML values) → dict."""
    overrides = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError("--set expects key=value, got {!r}".format(item))
        overrides[key.strip()] = yaml.safe_load(value)
    return overrides


def json_safe(value):
    """``value`` with numpy scalars as Python numbers and NaN/inf as None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):   # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
