"""One validation layer for every input: walker configs, calibration specs, sweep files and CLI options.

A file or option is described once, as a frozen dataclass whose fields carry a :func:`number`,
:func:`integer`, :func:`choice`, :func:`text`, :func:`flag`, :func:`numbers` or :func:`table`
spec (type, allowed range, unit, doc, optional default). :func:`build` turns a parsed TOML table
into the dataclass, checking every key:

- an unknown key is an error with a did-you-mean suggestion; a missing key without a default is an error;
- a value of the wrong type, NaN/inf, or outside its range is an error naming the field, the value
  and the allowed range with its unit; integers are checked exactly (a 400-digit integer is "out of
  range", never an ``OverflowError``), and a non-integral value for an integer field is refused, not
  truncated;
- after a dataclass is built, its ``validate(path)`` method (if any) runs the cross-checks that
  involve several fields.

:func:`read_toml` reads a file so that nothing but :class:`ConfigError` escapes (missing file,
directory, unreadable, not UTF-8, invalid TOML). :func:`arg_type` makes an ``argparse`` type from
the same specs, so CLI options and file fields share one set of messages. Nothing is clamped,
rounded or defaulted silently.
"""

from __future__ import annotations

import dataclasses
import decimal
import functools
import difflib
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping

MAX_FILE_BYTES = 4 * 1024 * 1024
"""Input files larger than this are refused (every shipped file is a few kB)."""


class ConfigError(ValueError):
    """An input value, key, file or option is invalid; the message names the field."""


_MISSING = dataclasses.MISSING


def _field(kind: str, default: Any = _MISSING, **meta) -> Any:
    meta["kind"] = kind
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def number(lo: float, hi: float, unit: str = "", doc: str = "", *, lo_open: bool = False,
           hi_open: bool = False, default: Any = _MISSING) -> Any:
    """A finite real number in [lo, hi] ((lo, hi] with ``lo_open``, [lo, hi) with ``hi_open``)."""
    return _field("number", default, lo=lo, hi=hi, unit=unit, doc=doc, lo_open=lo_open, hi_open=hi_open)


def integer(lo: int, hi: int, unit: str = "", doc: str = "", *, default: Any = _MISSING) -> Any:
    """An integer in [lo, hi]; 3.0 is accepted as 3, 3.5 is refused."""
    return _field("integer", default, lo=lo, hi=hi, unit=unit, doc=doc)


def choice(choices: tuple[str, ...], doc: str = "", *, default: Any = _MISSING) -> Any:
    """One string out of ``choices``."""
    return _field("choice", default, choices=tuple(choices), doc=doc)


def text(doc: str = "", *, max_len: int = 4096, default: Any = _MISSING) -> Any:
    """A non-empty string (names, paths)."""
    return _field("text", default, doc=doc, max_len=max_len)


def flag(doc: str = "", *, default: Any = _MISSING) -> Any:
    """A boolean (TOML true/false only)."""
    return _field("flag", default, doc=doc)


def numbers(lo: float, hi: float, unit: str = "", doc: str = "", *, min_len: int = 1, max_len: int = 100000,
            increasing: bool = False, default: Any = _MISSING) -> Any:
    """A list of numbers, each in [lo, hi]; ``increasing``: strictly increasing."""
    return _field("numbers", default, lo=lo, hi=hi, unit=unit, doc=doc, min_len=min_len, max_len=max_len,
                  increasing=increasing, lo_open=False, hi_open=False)


def texts(doc: str = "", *, min_len: int = 1, max_len: int = 1000, unique: bool = True,
          choices: tuple[str, ...] | None = None, default: Any = _MISSING) -> Any:
    """A list of strings (optionally each one of ``choices``), no duplicates by default."""
    return _field("texts", default, doc=doc, min_len=min_len, max_len=max_len, unique=unique, choices=choices)


def grid(lo: float, hi: float, unit: str = "", doc: str = "", *, max_len: int = 100000,
         default: Any = _MISSING) -> Any:
    """Values given as a list (strictly increasing) or as ``{ start, stop, step }`` (stop included and
    on the grid: start + k step)."""
    return _field("grid", default, lo=lo, hi=hi, unit=unit, doc=doc, max_len=max_len, lo_open=False, hi_open=False)


def names(doc: str = "", *, max_len: int = 1000, default: Any = _MISSING) -> Any:
    """One string or a list of distinct strings (always returned as a tuple)."""
    return _field("names", default, doc=doc, max_len=max_len)


def table(doc: str = "", *, default: Any = _MISSING) -> Any:
    """A nested table built into the field's dataclass type."""
    return _field("table", default, doc=doc)


def mapping(doc: str = "", *, default: Any = _MISSING) -> Any:
    """A free-form table (string keys); its values are checked by the owner's ``validate``."""
    return _field("mapping", default, doc=doc)


def tables(doc: str = "", *, max_len: int = 1000, default: Any = _MISSING) -> Any:
    """An array of tables (``[[name]]``), each built into the element dataclass of ``tuple[Cls, ...]``."""
    return _field("tables", default, doc=doc, max_len=max_len)


def did_you_mean(key: str, options) -> str:
    near = difflib.get_close_matches(str(key), [str(o) for o in options], n=1)
    return f"; did you mean '{near[0]}'?" if near else ""


def _show(value: Any) -> str:
    """repr of a value for a message, shortened (a 400-digit integer must not flood the terminal)."""
    try:
        r = repr(value)
    except ValueError:  # an integer beyond sys.get_int_max_str_digits() (4300 digits) cannot be printed
        r = (f"<an integer of about {value.bit_length() * 3 // 10 + 1} digits>" if isinstance(value, int)
             else f"<a {type(value).__name__} holding an integer too long to print>")
    return r if len(r) <= 60 else r[:40] + f"...({len(r)} characters)"


def range_text(meta: Mapping[str, Any]) -> str:
    """'[lo, hi] unit' as used in every message."""
    left = "(" if meta.get("lo_open") else "["
    right = ")" if meta.get("hi_open") else "]"
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    return f"{left}{meta['lo']:g}, {meta['hi']:g}{right}{unit}"


def check_number(path: str, value: Any, meta: Mapping[str, Any]) -> float:
    # (the range text is formatted only for a message: a calibration generation checks 65,536 numbers)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path} = {_show(value)}: must be a number in {range_text(meta)}")
    if isinstance(value, int):  # int-float comparison is exact: float() of a 400-digit integer overflows
        if not meta["lo"] <= value <= meta["hi"]:
            raise ConfigError(f"{path} = {_show(value)}: allowed range is {range_text(meta)}")
        value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{path} = {value!r}: must be a finite number in {range_text(meta)}")
    lo, hi = meta["lo"], meta["hi"]
    bad_lo = value <= lo if meta.get("lo_open") else value < lo
    bad_hi = value >= hi if meta.get("hi_open") else value > hi
    if bad_lo or bad_hi:
        raise ConfigError(f"{path} = {value!r}: allowed range is {range_text(meta)}")
    return float(value)


def check_integer(path: str, value: Any, meta: Mapping[str, Any]) -> int:
    rng = f"[{meta['lo']}, {meta['hi']}]" + (f" {meta['unit']}" if meta.get("unit") else "")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path} = {_show(value)}: must be an integer in {rng}")
    if isinstance(value, float):
        if not math.isfinite(value) or value != math.floor(value):
            raise ConfigError(f"{path} = {_show(value)}: must be an integer in {rng} (not rounded)")
        value = int(value)
    if not meta["lo"] <= value <= meta["hi"]:
        raise ConfigError(f"{path} = {_show(value)}: must be an integer in {rng}")
    return int(value)


def check_value(path: str, value: Any, meta: Mapping[str, Any], ftype: Any = None) -> Any:
    """Check one value against its spec; returns the value in its canonical type."""
    kind = meta.get("kind", "number")
    if kind == "number":
        return check_number(path, value, meta)
    if kind == "integer":
        return check_integer(path, value, meta)
    if kind == "choice":
        if not isinstance(value, str) or value not in meta["choices"]:
            hint = did_you_mean(value, meta["choices"]) if isinstance(value, str) else ""
            raise ConfigError(f"{path} = {_show(value)}: must be one of {', '.join(meta['choices'])}{hint}")
        return value
    if kind == "text":
        if not isinstance(value, str) or not value.strip() or len(value) > meta["max_len"] or "\x00" in value:
            raise ConfigError(f"{path} = {_show(value)}: must be a non-empty string (at most {meta['max_len']} "
                              "characters)")
        return value
    if kind == "flag":
        if not isinstance(value, bool):
            raise ConfigError(f"{path} = {_show(value)}: must be true or false")
        return value
    if kind == "numbers":
        seq = _check_list(path, value, meta, "numbers")
        out = tuple(check_number(f"{path}[{i}]", v, meta) for i, v in enumerate(seq))
        if meta.get("increasing") and any(b <= a for a, b in zip(out, out[1:])):
            raise ConfigError(f"{path} = {_show(list(out))}: must be strictly increasing")
        return out
    if kind == "texts":
        seq = _check_list(path, value, meta, "strings")
        out = []
        for i, v in enumerate(seq):
            if meta.get("choices"):
                out.append(check_value(f"{path}[{i}]", v, {"kind": "choice", "choices": meta["choices"]}))
            else:
                out.append(check_value(f"{path}[{i}]", v, {"kind": "text", "max_len": 4096}))
        if meta.get("unique") and len(set(out)) != len(out):
            dup = next(v for v in out if out.count(v) > 1)
            raise ConfigError(f"{path}: '{dup}' is listed twice")
        return tuple(out)
    if kind == "grid":
        return check_grid(path, value, meta)
    if kind == "names":
        seq = [value] if isinstance(value, str) else value
        return check_value(path, seq, {"kind": "texts", "min_len": 1, "max_len": meta["max_len"], "unique": True,
                                       "choices": None})
    if kind == "mapping":
        if not isinstance(value, Mapping):
            raise ConfigError(f"[{path}] must be a table of key = value pairs, got {_show(value)}")
        return dict(value)
    raise AssertionError(f"unknown field kind {kind!r}")


def check_grid(path: str, value: Any, meta: Mapping[str, Any]) -> tuple[float, ...]:
    """A list of numbers or a { start, stop, step } table (see :func:`grid`), as a tuple of floats."""
    if isinstance(value, Mapping):
        keys = {"start", "stop", "step"}
        for k in value:
            if k not in keys:
                raise ConfigError(f"unknown key '{path}.{k}'{did_you_mean(k, keys)} (a range is {{ start, stop, step }})")
        for k in sorted(keys):
            if k not in value:
                raise ConfigError(f"missing key '{path}.{k}' (a range is {{ start, stop, step }})")
        start = check_number(f"{path}.start", value["start"], meta)
        stop = check_number(f"{path}.stop", value["stop"], meta)
        step = check_number(f"{path}.step", value["step"], {**meta, "lo": 0, "lo_open": True,
                                                              "hi": max(meta["hi"] - meta["lo"], 1e-300)})
        if stop < start:
            raise ConfigError(f"{path}: stop = {stop:g} is below start = {start:g} (an inverted range)")
        n = (stop - start) / step
        if not n < meta["max_len"]:  # also n = inf (a step far below the range): round(inf) would overflow
            raise ConfigError(f"{path}: {n + 1:.6g} values, more than the {meta['max_len']} allowed")
        k = round(n)
        if abs(n - k) > 1e-9 * max(1.0, n):
            raise ConfigError(f"{path}: stop = {stop:g} is not start + k * step (start {start:g}, step {step:g}); "
                              f"the nearest stops are {start + math.floor(n) * step:g} and {start + math.ceil(n) * step:g}")
        if k + 1 > meta["max_len"]:
            raise ConfigError(f"{path}: {k + 1} values, more than the {meta['max_len']} allowed")
        d0, ds = decimal.Decimal(repr(start)), decimal.Decimal(repr(step))  # start + i step as written, exactly:
        return tuple(float(d0 + i * ds) for i in range(int(k) + 1))  # no float noise, nothing rounded
    if isinstance(value, (list, tuple)):
        if not value:
            raise ConfigError(f"{path} = []: must list at least one value")
        return check_value(path, value, {**meta, "kind": "numbers", "min_len": 1, "increasing": True})
    raise ConfigError(f"{path} = {_show(value)}: must be a list of numbers or {{ start, stop, step }}")


def _check_list(path: str, value: Any, meta: Mapping[str, Any], what: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{path} = {_show(value)}: must be a list of {what}")
    if not meta["min_len"] <= len(value) <= meta["max_len"]:
        raise ConfigError(f"{path}: must list {meta['min_len']} to {meta['max_len']} {what}, got {len(value)}")
    return list(value)


@functools.lru_cache(maxsize=None)
def fields_of(cls: type) -> Mapping[str, dataclasses.Field]:
    """A dataclass's fields by name, once per class."""
    return types.MappingProxyType({f.name: f for f in dataclasses.fields(cls)})


@functools.lru_cache(maxsize=None)
def hints(cls: type) -> Mapping[str, Any]:
    """``typing.get_type_hints(cls)``, once per class (it re-evaluates every annotation on each call, which
    was most of a calibration generation's host time: 512 candidates' configs built and overridden)."""
    return types.MappingProxyType(typing.get_type_hints(cls))


def _build_tables(full: str, value: Any, f: dataclasses.Field, hint: Any) -> tuple:
    """An array of tables ([[full]]) built and checked entry by entry."""
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, Mapping) for v in value):
        raise ConfigError(f"{full} must be an array of tables ([[{full}]]), got {_show(value)}")
    if len(value) > f.metadata["max_len"]:
        raise ConfigError(f"{full}: at most {f.metadata['max_len']} entries, got {len(value)}")
    elem = typing.get_args(hint)[0]
    return tuple(build(elem, v, f"{full}[{i}]") for i, v in enumerate(value))


def build(cls: type, data: Any, path: str = "") -> Any:
    """Build dataclass ``cls`` from a parsed table, validating every key (see module docstring)."""
    where = f"[{path}]" if path else "the file"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be a table, got {_show(data)}")
    fields = fields_of(cls)
    hints_ = hints(cls)
    for key in data:
        if key not in fields:
            full = f"{path}.{key}" if path else str(key)
            raise ConfigError(f"unknown key '{full}'{did_you_mean(key, fields)}")
    kwargs = {}
    for name, f in fields.items():
        full = f"{path}.{name}" if path else name
        kind = f.metadata.get("kind")
        if name not in data:
            if f.default is not _MISSING or f.default_factory is not _MISSING:  # type: ignore[misc]
                if kind == "table" and f.default_factory is not _MISSING:  # type: ignore[misc]
                    kwargs[name] = build(hints_[name], {}, full)  # defaults of the sub-table, validated
                continue
            raise ConfigError(f"missing key '{full}'")
        value = data[name]
        if kind == "table":
            kwargs[name] = build(hints_[name], value, full)
        elif kind == "tables":
            kwargs[name] = _build_tables(full, value, f, hints_[name])
        else:
            kwargs[name] = check_value(full, value, f.metadata, hints_.get(name))
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if callable(check):
        check(path)
    return obj


def rebuild(obj: Any, changes: Mapping[str, Any], path: str = "") -> Any:
    """The built dataclass ``obj`` with the nested ``changes`` (a parsed table's shape: tables of values)
    applied: every changed value checked as :func:`build` checks it, and the ``validate`` of every table
    that changed (and of those above it) run again. Equal to :func:`build` of the changed data, at the
    cost of the changes only (a calibration makes 512 candidates of one base walker a generation)."""
    cls = type(obj)
    fields = fields_of(cls)
    hints_ = hints(cls)
    kwargs = {}
    for key, value in changes.items():
        full = f"{path}.{key}" if path else str(key)
        if key not in fields:
            raise ConfigError(f"unknown key '{full}'{did_you_mean(key, fields)}")
        f = fields[key]
        kind = f.metadata.get("kind")
        if kind == "table":
            if not isinstance(value, (dict, Mapping)):  # (dict first: typing's isinstance is slow)
                raise ConfigError(f"[{full}] must be a table, got {_show(value)}")
            kwargs[key] = rebuild(getattr(obj, key), value, full)
        elif kind == "tables":  # an array of tables is replaced whole
            kwargs[key] = _build_tables(full, value, f, hints_[key])
        else:
            kwargs[key] = check_value(full, value, f.metadata, hints_.get(key))
    # a copy with the changed fields: what dataclasses.replace makes (no config class has __post_init__ or
    # init=False fields, which replace would run or refuse), without its pass over every field
    new = object.__new__(cls)
    new.__dict__.update(obj.__dict__)
    new.__dict__.update(kwargs)
    check = getattr(new, "validate", None)
    if callable(check):
        check(path)
    return new


def field_meta(cls: type, name: str) -> Mapping[str, Any]:
    """The spec of one field (for messages and CLI options)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata
    raise KeyError(name)


def read_toml(path: str | Path, what: str = "config") -> dict:
    """Parse a TOML file; every failure is a :class:`ConfigError` naming the file."""
    p = Path(path)
    try:
        if not p.exists():
            raise ConfigError(f"{what} file not found: {p}")
        if not p.is_file():
            raise ConfigError(f"{what} path is not a file: {p}")
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(f"{what} file {p} is {size} bytes: larger than {MAX_FILE_BYTES} bytes, not a {what}")
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read {what} file {p}: {exc.strerror or exc}") from None
    return parse_toml(raw, str(p), what)


def parse_toml(raw: bytes | str, name: str = "<text>", what: str = "config") -> dict:
    """Parse TOML bytes or text; every failure is a :class:`ConfigError`."""
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{name}: not a UTF-8 text file (invalid byte at position {exc.start}): "
                              f"a {what} must be TOML text") from None
    if raw.startswith("\ufeff"):
        raw = raw[1:]
    try:
        return tomllib.loads(raw)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: invalid TOML: {exc}") from None
    except (RecursionError, ValueError, OverflowError) as exc:  # deeply nested or absurd documents
        raise ConfigError(f"{name}: invalid TOML: {type(exc).__name__}: {exc}") from None


def parse_value(raw: str) -> Any:
    """A command-line value as a TOML value (``1.5``, ``true``, ``"x"``), or the bare string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError, ValueError, OverflowError):
        return raw


def arg_type(meta: Mapping[str, Any], option: str):
    """An ``argparse`` type function checking a CLI option against a field spec."""
    def convert(text_value: str):
        value = parse_value(text_value) if meta.get("kind") in ("number", "integer", "flag") else text_value
        try:
            return check_value(option, value, meta)
        except ConfigError as exc:
            import argparse

            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = option  # argparse names the type in its "invalid ... value" message
    return convert


def to_dict(obj: Any) -> Any:
    """A built dataclass back to plain TOML-able data (tuples to lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj
