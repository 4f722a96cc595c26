"""Declarative configuration: every component's parameters are a frozen dataclass whose
fields are declared with :func:`knob` (default, meaning, unit, bounds); one checker
(:func:`build`, :func:`check`) validates any of them, so a rule is written once, next to
the parameter, and every message names the parameter by its full key
(``matcher.min_overlap``).

Sections nest: a field whose default is itself such a dataclass is a section
(``cells``, ``matcher``, ...).  :func:`as_dict` gives the plain nested values (for a
map file or the parameter server), :func:`markdown_table` and :func:`commented_yaml`
the documentation, generated from the same declarations.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

from .errors import ConfigError

_META = "ndt2d_knob"


@dataclasses.dataclass(frozen=True)
class Knob:
    """What a parameter may hold: ``kind`` (bool, int, float, str or tuple), bounds
    (``gt``, ``ge``, ``lt``, ``le``; for tuples, of each element), ``choices`` (str),
    ``length`` (tuples: exact length; ``min_length``), ``inf`` (float: +inf allowed)."""

    doc: str
    unit: str = ""
    gt: Optional[float] = None
    ge: Optional[float] = None
    lt: Optional[float] = None
    le: Optional[float] = None
    choices: Optional[Tuple[str, ...]] = None
    length: Optional[int] = None
    min_length: int = 0
    inf: bool = False


def knob(default: Any, doc: str, unit: str = "", **rules) -> Any:
    """A dataclass field with its documentation and rules (see :class:`Knob`)."""
    spec = Knob(doc, unit, **rules)
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return dataclasses.field(default=value, metadata={_META: spec})
    return dataclasses.field(default=default, metadata={_META: spec})


def section(cls) -> Any:
    """A dataclass field holding the section ``cls`` (its defaults)."""
    return dataclasses.field(default_factory=cls)


def _knobs(cls) -> Iterator[Tuple[dataclasses.Field, Optional[Knob]]]:
    for f in dataclasses.fields(cls):
        yield f, f.metadata.get(_META)


def is_section(value: Any) -> bool:
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def _default(cls, f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


# ------------------------------------------------------------------ values
def _number(key: str, value: Any, integer: bool, allow_inf: bool) -> Any:
    if isinstance(value, str):
        text = value.strip().lower()
        # YAML 1.1 reads 1e-4 (no dot) as a string, and .inf is YAML's infinity.
        try:
            value = float(text.replace(".inf", "inf")) if text not in ("nan", ".nan") else value
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError("parameter '{}' must be {}, got {!r}".format(key, "an integer" if integer else "a number",
                                                                      value))
    if integer:
        if isinstance(value, numbers.Integral):
            return int(value)
        if math.isfinite(value) and float(value).is_integer():
            return int(value)
        raise ConfigError("parameter '{}' must be an integer, got {!r}".format(key, value))
    value = float(value)
    if math.isnan(value) or (math.isinf(value) and not (allow_inf and value > 0)):
        raise ConfigError("parameter '{}' must be a finite number{}, got {!r}".format(
            key, " (or .inf)" if allow_inf else "", value))
    return value


def _bounded(key: str, value: float, spec: Knob) -> None:
    for bound, ok, word in ((spec.gt, lambda v, b: v > b, ">"), (spec.ge, lambda v, b: v >= b, ">="),
                            (spec.lt, lambda v, b: v < b, "<"), (spec.le, lambda v, b: v <= b, "<=")):
        if bound is not None and not ok(value, bound):
            raise ConfigError("parameter '{}' must be {} {:g}, got {!r}".format(key, word, bound, value))


def coerce(key: str, value: Any, default: Any, spec: Optional[Knob]) -> Any:
    """``value`` as the kind of ``default``, checked against ``spec``; raises
    ConfigError naming ``key``."""
    spec = spec or Knob("")
    if isinstance(default, bool):
        if isinstance(value, str) and value.strip().lower() in ("true", "false"):
            return value.strip().lower() == "true"
        if not isinstance(value, bool):
            raise ConfigError("parameter '{}' must be true or false, got {!r}".format(key, value))
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError("parameter '{}' must be text, got {!r}".format(key, value))
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError("parameter '{}' must be one of {}, got {!r}".format(key, ", ".join(spec.choices), value))
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError("parameter '{}' must be a list, got {!r}".format(key, value))
        if spec.length is not None and len(value) != spec.length:
            raise ConfigError("parameter '{}' must be a list of {} numbers, got {!r}".format(key, spec.length, value))
        if len(value) < spec.min_length:
            raise ConfigError("parameter '{}' must hold at least {} numbers, got {!r}".format(
                key, spec.min_length, value))
        integer = bool(default) and all(isinstance(v, int) and not isinstance(v, bool) for v in default)
        items = tuple(_number(key, v, integer, spec.inf) for v in value)
        for item in items:
            _bounded(key, item, spec)
        return items
    if isinstance(default, (int, float)):
        number = _number(key, value, isinstance(default, int), spec.inf)
        _bounded(key, number, spec)
        return number
    raise ConfigError("parameter '{}' has an unsupported default {!r}".format(key, default))


# ------------------------------------------------------------------ sections
def build(cls, values: Optional[Mapping[str, Any]] = None, prefix: str = "", base: Any = None) -> Any:
    """An instance of the section ``cls`` from nested ``values`` over ``base`` (default:
    the defaults), every value coerced and checked, then the section's own
    ``check()`` (cross-parameter rules).  Unknown keys are an error that lists the
    known ones."""
    base = base if base is not None else cls()
    values = dict(values or {})
    if not isinstance(values, dict):
        raise ConfigError("parameter '{}' must be a mapping of parameters, got {!r}".format(prefix.rstrip("."), values))
    known = {f.name: (f, spec) for f, spec in _knobs(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError("unknown parameter(s) {} (known here: {})".format(
            ", ".join("'{}{}'".format(prefix, k) for k in unknown), ", ".join(prefix + k for k in sorted(known))))
    changes = {}
    for name, value in values.items():
        f, spec = known[name]
        current = getattr(base, name)
        if is_section(current):
            if value is None:
                continue
            if not isinstance(value, Mapping):
                raise ConfigError("parameter '{}{}' is a section: give a mapping of its parameters, got {!r}".format(
                    prefix, name, value))
            changes[name] = build(type(current), value, prefix + name + ".", current)
        else:
            changes[name] = coerce(prefix + name, value, _default(cls, f), spec)
    result = dataclasses.replace(base, **changes) if changes else base
    _cross_check(result, prefix)
    return result


def _cross_check(instance: Any, prefix: str) -> None:
    own = getattr(instance, "check", None)
    if own is None:
        return
    try:
        own()
    except ConfigError as error:
        text = str(error)
        raise ConfigError(text.replace("'@", "'" + prefix)) from None


def check(instance: Any, prefix: str = "") -> Any:
    """``instance`` (a section built in code, e.g. with ``dataclasses.replace``) checked
    as :func:`build` checks values; returns it."""
    for f, spec in _knobs(type(instance)):
        value = getattr(instance, f.name)
        if is_section(value):
            check(value, prefix + f.name + ".")
            continue
        coerce(prefix + f.name, value, _default(type(instance), f), spec)
    _cross_check(instance, prefix)
    return instance


def as_dict(instance: Any) -> Dict[str, Any]:
    """The nested plain values of a section (tuples as lists)."""
    out: Dict[str, Any] = {}
    for f, _ in _knobs(type(instance)):
        value = getattr(instance, f.name)
        if is_section(value):
            out[f.name] = as_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def flatten(values: Mapping[str, Any], prefix: str = "") -> Dict[str, Any]:
    """{'a.b': v} of nested mappings."""
    out: Dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, prefix + key + "."))
        else:
            out[prefix + key] = value
    return out


def nest(values: Mapping[str, Any]) -> Dict[str, Any]:
    """Nested mappings of {'a.b': v} keys (keys without a dot stay at the top)."""
    out: Dict[str, Any] = {}
    for key, value in values.items():
        parts = key.split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError("parameter '{}' is both a value and a section".format(key))
        node[parts[-1]] = value
    return out


def differences(instance: Any, base: Any) -> Dict[str, Any]:
    """The nested values of ``instance`` that differ from ``base``."""
    mine, theirs = flatten(as_dict(instance)), flatten(as_dict(base))
    return nest({k: v for k, v in mine.items() if theirs.get(k) != v})


# ------------------------------------------------------------------ documentation
def _text(value: Any, exact: bool = False) -> str:
    """A value as YAML text (``exact``: floats in full, so that they read back equal)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value == math.inf:
            return ".inf"
        return repr(value) if exact else "{:g}".format(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_text(v, exact) for v in value) + "]"
    if isinstance(value, str):
        return value if value else "''"
    return str(value)


def rows(cls, prefix: str = "") -> List[Tuple[str, str, str, str]]:
    """(key, default, unit, meaning) of every parameter of ``cls``, sections expanded."""
    out = []
    for f, spec in _knobs(cls):
        default = _default(cls, f)
        if is_section(default):
            out.extend(rows(type(default), prefix + f.name + "."))
            continue
        doc = spec.doc.replace("|", "\\|") if spec else ""
        if spec and spec.choices:
            doc += " (" + " \\| ".join(spec.choices) + ")"
        out.append((prefix + f.name, _text(default), spec.unit if spec else "", doc))
    return out


def markdown_table(cls, prefix: str = "", defaults: Any = None) -> str:
    """A Markdown table of the parameters of ``cls`` (``defaults``: an instance whose
    values are shown instead of the class's)."""
    lines = ["| parameter | default | unit | meaning |", "|---|---|---|---|"]
    values = flatten(as_dict(defaults)) if defaults is not None else None
    for key, default, unit, doc in rows(cls, prefix):
        if values is not None:
            default = _text(tuple(values[key[len(prefix):]]) if isinstance(values[key[len(prefix):]], list)
                            else values[key[len(prefix):]])
        lines.append("| `{}` | `{}` | {} | {} |".format(key, default, unit, doc))
    return "\n".join(lines)


def commented_yaml(instance: Any, indent: int = 0, headers: Optional[Mapping[str, str]] = None) -> str:
    """``instance`` as YAML with every parameter preceded by a comment giving its
    meaning, unit and rules (the style of robot_localization's and slam_toolbox's YAML)."""
    pad = " " * indent
    lines: List[str] = []
    for f, spec in _knobs(type(instance)):
        value = getattr(instance, f.name)
        if is_section(value):
            header = (headers or {}).get(f.name)
            if header:
                lines.append("")
                lines.append(pad + "# " + "-" * (76 - indent))
                for part in header.splitlines():
                    lines.append(pad + "# " + part)
            lines.append(pad + f.name + ":")
            lines.append(commented_yaml(value, indent + 2))
            continue
        if spec is not None:
            note = spec.doc
            if spec.unit:
                note += " [" + spec.unit + "]"
            if spec.choices:
                note += " (" + " | ".join(spec.choices) + ")"
            lines.extend(_wrap(note, pad + "# "))
        lines.append("{}{}: {}".format(pad, f.name, _text(value, exact=True)))
    return "\n".join(lines)


def _wrap(text: str, lead: str, width: int = 92) -> List[str]:
    words, out, line = text.split(), [], lead
    for word in words:
        if len(line) + len(word) + 1 > width and line.strip() != lead.strip():
            out.append(line.rstrip())
            line = lead
        line += word + " "
    if line.strip() != lead.strip():
        out.append(line.rstrip())
    return out


def keys(cls, prefix: str = "") -> Sequence[str]:
    """Every full parameter key of ``cls``."""
    return [row[0] for row in rows(cls, prefix)]
