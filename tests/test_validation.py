"""Issue 9: bad input never crashes and never runs silently wrong (property-based, through every loader).

For every loader -- walker configs (dict and file), calibration specs, sweep files and text, ``--set``
overrides and CLI option types -- generated and mutated input either gives a valid object or raises
:class:`ConfigError` naming a field, key or file; never any other exception. A returned object passes
the cross-checks (round trip, mass fractions, contact thresholds, sole geometry, whole numbers of steps,
canonical types), and a mutated value that is accepted is stored exactly as given (an integer field
refuses 512.9, a float field stores 3 as 3.0, nothing is clamped, rounded or truncated).

Loaders only: nothing here compiles JAX code or simulates. The hypothesis profile ``mjx-walker``
(derandomized, no example database) makes every run test the same examples.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import math
import tomllib
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st

from mjx_walker.model import body
from mjx_walker.experiments import calibrate
from mjx_walker import cli
from mjx_walker.config import walker_config as config
from mjx_walker.config import schema
from mjx_walker.experiments import sweep
from mjx_walker.config.walker_config import ConfigError

settings.register_profile("mjx-walker", derandomize=True, database=None, deadline=None, max_examples=150,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                 HealthCheck.filter_too_much])
settings.load_profile("mjx-walker")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
WALKER_FILES = sorted([CONFIGS / "default.toml", CONFIGS / "substitute.toml", CONFIGS / "substitute_gains.toml",
                       *(CONFIGS / "calibration").glob("*_best.toml")])
SPEC_FILES = sorted([*CONFIGS.glob("calibrate*.toml"), *(CONFIGS / "calibration").glob("*_calibrate.toml")])
SWEEP_FILES = sorted((ROOT / "sweeps").glob("*.toml"))
SMOKE = ROOT / "sweeps" / "smoke.toml"
MISSING = object()


def _spec_raw(path: Path) -> dict:
    """A shipped calibration spec with its base_config made absolute (so a copy anywhere still resolves)."""
    raw = tomllib.loads(path.read_text())
    raw["base_config"] = str(config.resolve_config(raw["base_config"], path.parent))
    return raw


WALKER = {p.stem: tomllib.loads(p.read_text()) for p in WALKER_FILES}
WALKER_FULL = {k: config.config_to_dict(config.config_from_dict(v)) for k, v in WALKER.items()}
"""The shipped configs with every defaulted key written out (so deleting one exercises its default)."""
SPECS = {p.stem: _spec_raw(p) for p in SPEC_FILES}
SWEEPS = {p.stem: tomllib.loads(p.read_text()) for p in SWEEP_FILES}


def _written_out(obj):
    """A built spec as a table with every field written out, but for the "not given" defaults ("" and [])."""
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.metadata.get("kind") in ("text", "texts") and v == f.default:
                continue
            out[f.name] = _written_out(v)
        return out
    if isinstance(obj, tuple):
        return [_written_out(v) for v in obj]
    return obj


SPECS_FULL = {k: _written_out(schema.build(calibrate.CalibSpec, v)) for k, v in SPECS.items()}
SWEEPS_FULL = {k: _written_out(schema.build(sweep.SweepSpec, v)) for k, v in SWEEPS.items()}
"""The same with every defaulted key written out (and ranges expanded to lists)."""


# --------------------------------------------------------------------------------------------------
# TOML writing, paths into nested data, the spec dataclasses
# --------------------------------------------------------------------------------------------------

def _toml_str(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_str(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def _dumps(data: dict) -> str:
    """Any nested dict of TOML values as a TOML document (top-level keys, inline tables below)."""
    return "".join(f"{_toml_str(str(k))} = {_toml_value(v)}\n" for k, v in data.items())


def _dotted(path) -> str:
    """('param', 3, 'lo') -> 'param[3].lo', as the messages write it."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def _get(node, path):
    for p in path:
        node = node[p]
    return node


def _set(node, path, value):
    _get(node, path[:-1])[path[-1]] = value


def _walk(node, prefix=()):
    """('table' | 'leaf', path) of every table and leaf; a list of scalars is a leaf, and so is each element."""
    if isinstance(node, dict):
        yield "table", prefix
        for k, v in node.items():
            yield from _walk(v, prefix + (k,))
    elif isinstance(node, list) and any(isinstance(v, dict) for v in node):
        for i, v in enumerate(node):
            yield from _walk(v, prefix + (i,))
    else:
        yield "leaf", prefix
        if isinstance(node, list):
            for i in range(len(node)):
                yield "leaf", prefix + (i,)


def _leaves(data):
    return [p for kind, p in _walk(data) if kind == "leaf"]


def _tables(data):
    return [p for kind, p in _walk(data) if kind == "table"]


@functools.lru_cache(maxsize=None)
def _fields(cls) -> dict:
    hints = typing.get_type_hints(cls)
    return {f.name: (f, hints[f.name]) for f in dataclasses.fields(cls)}


def _all_field_names(cls, seen=None) -> set:
    seen = set() if seen is None else seen
    if cls in seen:
        return set()
    seen.add(cls)
    names = set()
    for name, (f, hint) in _fields(cls).items():
        names.add(name)
        kind = f.metadata.get("kind")
        if kind == "table":
            names |= _all_field_names(hint, seen)
        elif kind == "tables":
            names |= _all_field_names(typing.get_args(hint)[0], seen)
    return names


FIELD_NAMES = sorted(_all_field_names(config.WalkerConfig) | _all_field_names(calibrate.CalibSpec)
                     | _all_field_names(sweep.SweepSpec))
WALKER_KEYS = sorted(_dotted(p) for p in _leaves(WALKER["default"]))
WALKER_TABLES = sorted(_dotted(p) for p in _tables(WALKER["default"]) if p)
NAMING = [n for n in FIELD_NAMES if len(n) >= 4] + ["unknown key", "missing key", "invalid TOML", "UTF-8", "file",
                                                    "objective term", "param", "variant", "axis", "config",
                                                    "override", "KEY=VALUE"]


def _names_something(msg: str, *extra: str) -> None:
    """A ConfigError message names a field, key or file."""
    assert msg.strip(), "empty ConfigError message"
    assert any(t in msg for t in (*NAMING, *extra)), f"message names no field, key or file: {msg!r}"


def _resolve(cls, obj, raw, path):
    """Follow ``path`` through the spec dataclass ``cls``, the built object and the raw table to the first leaf
    field: (field, built value, raw value of that field); None where the path leaves the schema."""
    while path:
        if not dataclasses.is_dataclass(cls) or not isinstance(path[0], str) or path[0] not in _fields(cls):
            return None
        f, hint = _fields(cls)[path[0]]
        kind = f.metadata.get("kind")
        obj = getattr(obj, path[0])
        raw = raw.get(path[0], MISSING) if isinstance(raw, dict) else MISSING
        path = path[1:]
        if kind == "table":
            cls = hint
            continue
        if kind == "tables":
            if not path or not isinstance(path[0], int):
                return None
            cls, obj, raw, path = typing.get_args(hint)[0], obj[path[0]], raw[path[0]], path[1:]
            continue
        return f, obj, raw
    return None


def _same_number(got, want) -> bool:
    if type(got) is not float or isinstance(want, bool) or not isinstance(want, (int, float)) or got != want:
        return False
    return not (isinstance(want, float) and math.copysign(1, got) != math.copysign(1, want))


def _check_field(meta, got, raw) -> None:
    """An accepted value is stored exactly as given, in its canonical type."""
    kind = meta["kind"]
    if raw is MISSING:
        return
    if kind == "number":
        assert _same_number(got, raw), (got, raw)
    elif kind == "integer":
        assert type(got) is int and got == raw, (got, raw)
    elif kind in ("choice", "text"):
        assert type(got) is str and got == raw, (got, raw)
    elif kind == "flag":
        assert got is raw, (got, raw)
    elif kind == "numbers" or (kind == "grid" and isinstance(raw, list)):
        assert len(got) == len(raw) and all(_same_number(g, r) for g, r in zip(got, raw)), (got, raw)
    elif kind == "grid":
        start, stop, step = (float(raw[k]) for k in ("start", "stop", "step"))
        n = (stop - start) / step
        assert len(got) == round(n) + 1 and got[0] == start, (got[:3], raw)
        assert all(type(v) is float for v in got) and all(b > a for a, b in zip(got, got[1:])), "not increasing"
        for i in sorted({0, 1, len(got) // 2, len(got) - 1}):
            if i < len(got):  # start + i step, not rounded to some number of decimals
                assert abs(got[i] - (start + i * step)) <= 1e-12 * max(abs(start), abs(stop), step), (i, got[i], raw)
        assert abs(got[-1] - stop) <= 1e-9 * max(1.0, n) * step + 1e-12 * max(abs(start), abs(stop)), (got[-1], raw)
    elif kind == "texts":
        assert got == tuple(raw), (got, raw)
    elif kind == "names":
        assert got == ((raw,) if isinstance(raw, str) else tuple(raw)), (got, raw)
    elif kind == "mapping":
        assert got == raw, (got, raw)


def _canonical(obj) -> None:
    """Every field of a built spec has its canonical type and lies in its range (recursively)."""
    for name, (f, hint) in _fields(type(obj)).items():
        meta, v = f.metadata, getattr(obj, name)
        kind = meta.get("kind")
        if kind == "table":
            _canonical(v)
        elif kind == "tables":
            assert type(v) is tuple
            for x in v:
                _canonical(x)
        elif kind == "number":
            assert type(v) is float and math.isfinite(v), (name, v)
            assert (v > meta["lo"] if meta["lo_open"] else v >= meta["lo"]), (name, v)
            assert (v < meta["hi"] if meta["hi_open"] else v <= meta["hi"]), (name, v)
        elif kind == "integer":
            assert type(v) is int and meta["lo"] <= v <= meta["hi"], (name, v)
        elif kind in ("numbers", "grid"):
            assert type(v) is tuple and all(type(x) is float and meta["lo"] <= x <= meta["hi"] for x in v), (name, v)
        elif kind in ("texts", "names"):
            assert type(v) is tuple and all(type(x) is str and x.strip() for x in v), (name, v)
        elif kind == "choice":
            assert v in meta["choices"], (name, v)
        elif kind == "flag":
            assert type(v) is bool, (name, v)
        elif kind == "mapping":
            assert type(v) is dict, (name, v)


def _ok_alone(value, meta):
    """An oracle independent of the schema code: whether ``value`` is valid for a scalar field on its own
    (None: no opinion)."""
    kind = meta.get("kind")
    if kind in ("number", "integer"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if kind == "integer":
            return (isinstance(value, int) or value.is_integer()) and meta["lo"] <= value <= meta["hi"]
        lo_ok = value > meta["lo"] if meta.get("lo_open") else value >= meta["lo"]
        hi_ok = value < meta["hi"] if meta.get("hi_open") else value <= meta["hi"]
        return lo_ok and hi_ok
    if kind == "choice":
        return isinstance(value, str) and value in meta["choices"]
    if kind == "flag":
        return isinstance(value, bool)
    if kind == "text":
        return isinstance(value, str) and bool(value.strip()) and len(value) <= meta["max_len"] and "\x00" not in value
    return None


def _short(value) -> str:
    try:
        return repr(value)[:200]
    except ValueError:  # an integer too long to print
        return "<huge integer>"


def _load(fn, *args, **kw):
    """(object, None) or (None, message); any exception other than ConfigError fails the test."""
    try:
        obj = fn(*args, **kw)
    except ConfigError as exc:
        event("refused")
        return None, str(exc)
    event("accepted")
    return obj, None


# --------------------------------------------------------------------------------------------------
# cross-checks of returned objects
# --------------------------------------------------------------------------------------------------

def _whole_steps(seconds: float, dt: float) -> int:
    n = seconds / dt
    k = round(n)
    assert abs(n - k) <= 1e-9 * max(1.0, n), f"{seconds} s is not a whole number of steps of {dt} s"
    return k


def _valid_walker(cfg: config.WalkerConfig) -> None:
    assert isinstance(cfg, config.WalkerConfig)
    _canonical(cfg)
    d = config.config_to_dict(cfg)
    assert config.config_from_dict(d) == cfg
    assert config.config_from_dict(tomllib.loads(config.dumps_toml(d))) == cfg
    b, g, o, s = cfg.body, cfg.ground, cfg.outcome, cfg.sim
    total = b.hat_mass_fraction + 2 * (b.thigh_mass_fraction + b.shank_mass_fraction + b.foot_mass_fraction)
    assert abs(total - 1) <= 1e-3
    assert b.gravity_m_s2 > 0
    assert g.contact_off_N <= g.contact_on_N < b.mass_kg * b.gravity_m_s2
    assert g.heel_x_m <= 0 <= g.heel_x_m + g.sole_length_m, "heel in front of or toe behind the ankle"
    assert 2 * g.inset_m < g.sole_length_m
    assert o.min_hip_height_m < b.thigh_length_m + b.shank_length_m + b.ankle_height_m
    dt = s.dt_s
    assert s.record_interval_s >= dt and _whole_steps(s.record_interval_s, dt) >= 1
    assert o.stall_window_s == 0 or _whole_steps(o.stall_window_s, dt) >= 1
    for t in (g.min_swing_s, cfg.walk.settle_s, cfg.push.onset_s, cfg.push.duration_s):
        _whole_steps(t, dt)
    de = cfg.delays
    for ms in (de.proprioceptive_ms, de.contact_ms, de.motor_ms, de.buffer_ms):
        _whole_steps(ms / 1000.0, dt)
        assert ms <= de.buffer_ms


def _valid_calibration(calib: calibrate.Calibration) -> None:
    spec = calib.spec
    _canonical(spec)
    base = config.config_from_dict(calib.base)
    _valid_walker(base)
    dt = base.sim.dt_s
    assert spec.param and all(h > 0 for h in spec.horizons_s)
    assert all(b > a for a, b in zip(spec.horizons_s, spec.horizons_s[1:]))
    for h in spec.horizons_s:
        _whole_steps(h, dt)
    _whole_steps(spec.settle_s, dt)
    assert _whole_steps(spec.record_interval_s, dt) >= 1
    for prm in spec.param:
        assert prm.lo < prm.hi and (prm.kind == "set" or prm.lo > 0)
        assert bool(prm.key) != bool(prm.keys)
        for k in prm.all_keys:
            # a number, or a list of numbers (a feedforward pattern) that only a scale may move
            assert config.field_spec(k)["kind"] == "number" or (config.field_spec(k)["kind"] == "numbers"
                                                                 and prm.kind != "set")
    ob = spec.objective
    assert set(ob.targets) == set(ob.tolerances) <= set(calibrate.OBJECTIVE_TERMS)
    assert all(math.isfinite(v) for v in ob.targets.values()) and all(v > 0 for v in ob.tolerances.values())
    d = copy.deepcopy(calib.base)
    for k, v in spec.overrides.items():
        config.set_dotted(d, k, v)
    cfg = config.config_from_dict(d)  # the search's own walker is valid and carries each override exactly
    _valid_walker(cfg)
    for k, v in spec.overrides.items():
        _check_field(config.field_spec(k), _get_attr(cfg, k), v)


def _get_attr(obj, dotted: str):
    for p in dotted.split("."):
        obj = getattr(obj, p)
    return obj


def _valid_sweep(sw: sweep.Sweep) -> None:
    spec = sw.spec
    _canonical(spec)
    assert all(0 <= t < 100 for t in spec.timing_pct)
    for vals in (spec.timing_pct, spec.magnitude_N, *(a.values for a in spec.axis)):
        assert all(b > a for a, b in zip(vals, vals[1:]))
    assert len(set(spec.modes)) == len(spec.modes)
    assert 1 <= sw.n_cases <= sweep.MAX_CASES
    dt = sw.dt
    assert _whole_steps(spec.horizon_s, dt) >= 1 and _whole_steps(spec.duration_s, dt) >= 1
    assert all(_whole_steps(d, dt) >= 1 for d in sw.durations)
    assert len({body.model_key(v) for v in sw.variants}) == 1
    for cfg in sw.variants[:2] + sw.variants[-1:]:
        _valid_walker(cfg)


def _check_applied_overrides(sw: sweep.Sweep) -> None:
    """The walkers of a sweep carry the file's [overrides] and each variant's overrides exactly."""
    variants = sw.spec.variant or (sweep.VariantSpec(name=""),)
    if sw.spec.axis or len(sw.variants) != len(sw.config_paths) * len(variants):
        return
    for i, cfg in enumerate(sw.variants):
        vs = variants[i % len(variants)]
        for k, v in {**sw.spec.overrides, **vs.overrides}.items():
            _check_field(config.field_spec(k), _get_attr(cfg, k), v)


# --------------------------------------------------------------------------------------------------
# strategies
# --------------------------------------------------------------------------------------------------

HUGE_INTS = [10 ** 400, -(10 ** 400), 2 ** 63, -(2 ** 63) - 1, 2 ** 64, 10 ** 4000]
ODD_FLOATS = [math.nan, math.inf, -math.inf, -0.0, 0.0, 1e308, -1e308, 5e-324, 1e-300, 2.2250738585072014e-308,
              1e16, 0.1 + 0.2]
ODD_STRINGS = ["", " ", "\t", "\x00", "é", "\u00e9\u0301", "😀", "a" * 5000, "x" * 300 + ".toml", "default", "none",
               "both", "contact", "euler", "sparse", "dense", "thigh", "set", "scale", "grid", "true", "1.5", "nan",
               "'", '"', "\\", "\n", "../default.toml", "/", ".", "controller.kappa", "body.mass_kg"]

_scalars = st.one_of(
    st.integers(), st.sampled_from(HUGE_INTS),
    st.floats(), st.sampled_from(ODD_FLOATS),
    st.booleans(),
    st.text(max_size=20), st.sampled_from(ODD_STRINGS),
)
_keys = st.one_of(st.sampled_from(FIELD_NAMES), st.text(max_size=12), st.sampled_from(WALKER_KEYS))
ANY_VALUE = st.recursive(_scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(_keys, c, max_size=3),
                         max_leaves=8)
"""Anything a TOML file can hold (no int beyond tomllib's 4300 digits)."""
ANY_PY_VALUE = ANY_VALUE | st.sampled_from([10 ** 5000, -(10 ** 5000), [1, 10 ** 5000]])
"""Anything a parsed table can hold, also from Python (integers too long to print)."""
RANDOM_DOC = st.dictionaries(_keys, ANY_VALUE, max_size=6)


def _near(old):
    """Values close to a shipped one: many valid (multiples, integral floats), many just invalid."""
    if isinstance(old, bool):
        return st.booleans() | st.sampled_from([0, 1, "true"])
    if isinstance(old, (int, float)):
        cands = [old, -old, old * 2, old * 3, old / 2, old + 1, old - 1, old + 0.5, old * 1.0001, old * (1 + 1e-7),
                 math.nextafter(float(old), math.inf), 0, 0.0, 1, str(old)]
        if float(old).is_integer():
            cands += [int(old), float(old), float(old) + 0.9]
        if isinstance(old, float):
            cands.append(round(old))
        span = abs(float(old)) + 1.0
        return st.sampled_from(cands) | st.floats(min_value=float(old) - span, max_value=float(old) + span) | \
            st.integers(min_value=-int(span) - 1, max_value=int(span) + 1)
    if isinstance(old, str):
        return st.sampled_from([old, old.upper(), old + "x", old[:-1], " " + old, old + "\x00", ""])
    if isinstance(old, list):
        cands = [old[::-1], old[:1], old[1:], old + old[-1:], [], [old], old * 2]
        if old and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in old):
            cands += [[v * 2 for v in old], [float(v) for v in old], [int(v) for v in old if float(v).is_integer()],
                      old + [old[-1] * 2 + 1]]
        return st.sampled_from(cands)
    if isinstance(old, dict):
        return st.just(old)
    return st.nothing()


def _grid_dicts():
    """{ start, stop, step } ranges, mostly well formed."""
    num = st.floats(min_value=-300, max_value=300, allow_nan=False) | st.integers(-300, 300) | \
        st.sampled_from([0, 5, 10, 0.1, 1 / 3, 1e-10, 5e-324, math.nan, -math.inf])
    step = st.floats(min_value=0.5, max_value=100) | st.sampled_from([0.1, 2.5, 5, 1e-9, 5e-324, 0, -5])
    return st.builds(lambda a, n, s: {"start": a, "stop": a + n * s if isinstance(a, (int, float)) else a, "step": s},
                     num, st.integers(0, 30), step) | st.fixed_dictionaries({"start": num, "stop": num, "step": step}) | \
        st.builds(lambda a, b, s: {"start": min(a, b), "stop": max(a, b), "step": s},  # a vanishing step
                  st.integers(-300, 300), st.integers(-300, 300), st.sampled_from([5e-324, 1e-320, 1e-300, 1e-12]))


def _value_for(data, old, *, py=False):
    s = st.one_of(_near(old), ANY_PY_VALUE if py else ANY_VALUE)
    if isinstance(old, dict) or (isinstance(old, list) and old and all(isinstance(v, (int, float)) for v in old)):
        s = s | _grid_dicts()
    return data.draw(s, label="value")


def _garbage(base: bytes):
    """Bytes for a file: binary noise, invalid UTF-8, random text, random TOML, damaged shipped files."""
    return st.one_of(
        st.binary(max_size=400),
        st.text(max_size=300).map(lambda s: s.encode("utf-8")),
        RANDOM_DOC.map(lambda d: _dumps(d).encode("utf-8")),
        st.integers(0, len(base)).map(lambda n: base[:n]),
        st.tuples(st.integers(0, len(base)), st.integers(0, 40), st.binary(max_size=12)).map(
            lambda t: base[:t[0]] + t[2] + base[t[0] + t[1]:]),
        st.tuples(st.integers(0, len(base)), st.sampled_from([b"\x80", b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x00",
                                                              b"[", b"]]", b'"', b"=", b"\n[body]\n"])).map(
            lambda t: base[:t[0]] + t[1] + base[t[0]:]),
        st.sampled_from([b"\xef\xbb\xbf" + base, base.replace(b"\n", b"\r\n"), base.decode().encode("utf-16"),
                         b"x = " + b"[" * 3000 + b"]" * 3000, b"x = {" * 2000, b"", b"\x00" * 64,
                         b"x = " + b"9" * 5000, b"x = 1e99999", b"x = 0." + b"1" * 5000]),
    )


# --------------------------------------------------------------------------------------------------
# walker configs
# --------------------------------------------------------------------------------------------------

def test_shipped_inputs_pass_every_cross_check():
    """The baseline the mutations start from: every shipped file loads and passes the cross-checks."""
    for p in WALKER_FILES:
        _valid_walker(config.load_config(p))
    for p in SPEC_FILES:
        _valid_calibration(calibrate.load_spec(p))
    for p in SWEEP_FILES:
        sw = sweep.load(p)
        _valid_sweep(sw)
        _check_applied_overrides(sw)


@given(st.data())
def test_walker_config_leaf_mutations(data):
    """A leaf replaced by any value: a valid config holding exactly that value, or a ConfigError naming the
    field (always, when the value is invalid on its own)."""
    d = copy.deepcopy(WALKER[data.draw(st.sampled_from(sorted(WALKER)), label="config")])
    path = data.draw(st.sampled_from(_leaves(d)), label="leaf")
    value = _value_for(data, _get(d, path), py=True)
    _set(d, path, value)
    where = _dotted(path)
    cfg, msg = _load(config.config_from_dict, d)
    note(f"{where} = {_short(value)}: {msg}")
    if isinstance(path[-1], int):  # an element of a list field (a feedforward pattern): a number of its range
        listed = _dotted(path[:-1])
        meta = dict(config.field_spec(listed), kind="number")
        stored = lambda c: _get_attr(c, listed)[path[-1]]
    else:
        meta = config.field_spec(where)
        stored = lambda c: _get_attr(c, where)
    if _ok_alone(value, meta) is False:
        assert cfg is None and where in msg, msg
    if cfg is None:
        _names_something(msg)
        return
    _valid_walker(cfg)
    _check_field(meta, stored(cfg), value)


@given(st.data())
def test_walker_config_deleted_key(data):
    """A deleted key is an error naming it (missing key), or its documented default is used."""
    d = copy.deepcopy(data.draw(st.sampled_from([WALKER, WALKER_FULL]))[
        data.draw(st.sampled_from(sorted(WALKER)), label="config")])
    path = _deletable(data, d, config.WalkerConfig)
    del _get(d, path[:-1])[path[-1]]
    cfg, msg = _load(config.config_from_dict, d)
    note(f"deleted {_dotted(path)}: {msg}")
    _check_deleted(config.WalkerConfig, path, cfg, msg)
    if cfg is not None:
        _valid_walker(cfg)


def _deletable(data, d, root):
    """A key (or list element) of ``d`` to delete; half the time one with a default."""
    paths = [p for p in _leaves(d) + _tables(d) if p]
    defaulted = [p for p in paths if (f := _field_at(root, p)) is not None and
                 (f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING)]
    return data.draw(st.sampled_from(defaulted) | st.sampled_from(paths) if defaulted else st.sampled_from(paths),
                     label="deleted")


def _field_at(root, path):
    """The dataclass field that ``path`` (keys and [[table]] indices) ends on, or None."""
    cls, i = root, 0
    while i < len(path):
        p = path[i]
        if not dataclasses.is_dataclass(cls) or not isinstance(p, str) or p not in _fields(cls):
            return None
        f, hint = _fields(cls)[p]
        if i == len(path) - 1:
            return f
        kind = f.metadata.get("kind")
        if kind == "table":
            cls = hint
        elif kind == "tables" and isinstance(path[i + 1], int):
            cls, i = typing.get_args(hint)[0], i + 1
        else:
            return None
        i += 1
    return None


def _check_deleted(root, path, obj, msg) -> None:
    """After deleting ``path``: 'missing key' naming it for a required field, its default for a defaulted one."""
    f = _field_at(root, path)
    if f is not None and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
        assert obj is None and f"missing key '{_dotted(path)}'" in msg, msg
    elif obj is None:
        _names_something(msg)
    elif f is not None:
        got = obj
        for p in path:
            got = got[p] if isinstance(p, int) else getattr(got, p)
        assert got == (f.default if f.default is not dataclasses.MISSING else f.default_factory()), (path, got)


def _unknown_key(data, d, cls_at):
    """Add a key that is no field to one of the tables of ``d``: (path of the table, key)."""
    tables = [p for p in _tables(d) if cls_at(p) is not None]
    path = data.draw(st.sampled_from(tables), label="table")
    known = set(_get(d, path)) | set(cls_at(path))
    key = data.draw(st.one_of(st.text(max_size=15), st.sampled_from(FIELD_NAMES + ["", " ", "muscles.SO", "kapa"]))
                    .filter(lambda k: k not in known), label="key")
    _get(d, path)[key] = data.draw(ANY_VALUE, label="value")
    return path, key


def _field_names_at(root):
    """For a table path of a raw spec: the names its dataclass (or { start, stop, step } range) allows, or None
    (free-form tables: [overrides], objective.targets)."""
    def at(path):
        cls = root
        i = 0
        while i < len(path):
            p = path[i]
            if not dataclasses.is_dataclass(cls) or not isinstance(p, str) or p not in _fields(cls):
                return None
            f, hint = _fields(cls)[p]
            kind = f.metadata.get("kind")
            if kind == "table":
                cls = hint
            elif kind == "tables" and i + 1 < len(path) and isinstance(path[i + 1], int):
                cls = typing.get_args(hint)[0]
                i += 1
            elif kind == "grid" and i == len(path) - 1:
                return ("start", "stop", "step")
            else:
                return None
            i += 1
        return tuple(_fields(cls))
    return at


@given(st.data())
def test_walker_config_unknown_key(data):
    """An added key that is no field is an error saying 'unknown key' and naming it."""
    d = copy.deepcopy(WALKER[data.draw(st.sampled_from(sorted(WALKER)), label="config")])
    path, key = _unknown_key(data, d, _field_names_at(config.WalkerConfig))
    cfg, msg = _load(config.config_from_dict, d)
    assert cfg is None and "unknown key" in msg and f"'{_dotted(path + (key,))}'" in msg, msg


@given(st.one_of(RANDOM_DOC, st.builds(lambda base, extra: {**base, **extra},
                                       st.sampled_from([copy.deepcopy(v) for v in WALKER.values()]), RANDOM_DOC)))
def test_walker_config_random_structure(doc):
    """Random tables (random keys, or a shipped config with random tables merged in): ConfigError or valid."""
    cfg, msg = _load(config.config_from_dict, doc)
    if cfg is None:
        _names_something(msg)
    else:
        _valid_walker(cfg)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("validation")


@given(raw=_garbage(WALKER_FILES[0].read_bytes()))
def test_walker_config_file_garbage(scratch, raw):
    """Any bytes as a walker config file: ConfigError naming the file or a field, or a valid config."""
    p = scratch / "walker.toml"
    p.write_bytes(raw)
    d, msg = _load(config.load_dict, p)
    if d is not None:
        cfg, msg = _load(config.config_from_dict, d)
        if cfg is not None:
            _valid_walker(cfg)
            return
        _names_something(msg)
    else:
        assert str(p) in msg, msg


_override_values = st.one_of(
    ANY_VALUE.map(_toml_value), st.text(max_size=20),
    st.sampled_from(["0", "1", "-1", "3", "3.0", "512.9", "1e400", "-1e400", "1" + "0" * 400, "9" * 5000, "nan",
                     "inf", "+inf", "-0.0", "0x10", "0o7", "1_000", "1__0", "true", "True", '"x"', "'x'", "[1, 2]",
                     "{a = 1}", "", "=", "0.0005", "0.005", "0.2", "56.7", "winter_hip", "dense", "\x00", "1 # c"]),
)
_override_keys = st.one_of(st.sampled_from(WALKER_KEYS), st.sampled_from(WALKER_TABLES), st.text(max_size=20),
                           st.builds(lambda a, b: f"{a}.{b}", st.sampled_from(WALKER_KEYS + WALKER_TABLES),
                                     st.text(max_size=6)), st.sampled_from(["", ".", "..", "body.", ".body"]))
def _near_items(data: dict, keys):
    """'KEY=VALUE' with VALUE near the key's value in ``data`` (as TOML text): many valid ones."""
    return st.sampled_from(sorted(keys)).flatmap(
        lambda k: _near(_get(data, k.split("."))).map(lambda v: f"{k}={_toml_value(v)}"))


OVERRIDES = st.one_of(_near_items(WALKER_FULL["default"], WALKER_KEYS), st.builds(lambda k, sep, v: f"{k}{sep}{v}", _override_keys, st.sampled_from(["=", " = ", "=="]),
                                _override_values), st.text(max_size=40))


@given(item=OVERRIDES)
def test_set_overrides_on_walker_configs(item):
    """``--set KEY=VALUE`` through parse_override + set_dotted + config_from_dict: ConfigError naming the key
    (always, for a value invalid on its own), or a config holding exactly the parsed value."""
    d = copy.deepcopy(WALKER["default"])

    def apply():
        key, value = config.parse_override(item)
        config.set_dotted(d, key, value)
        return key, value, config.config_from_dict(d)

    res, msg = _load(apply)
    note(f"{item!r:.200}: {msg}")
    if res is None:
        _names_something(msg, item.split("=")[0].strip())
        return
    key, value, cfg = res
    _valid_walker(cfg)
    meta = config.field_spec(key)
    assert _ok_alone(value, meta) is not False
    _check_field(meta, _get_attr(cfg, key), value)


@given(item=OVERRIDES)
def test_invalid_set_values_name_the_key(item):
    """An override value that is invalid on its own is always refused, naming the key."""
    try:
        key, value = config.parse_override(item)
        meta = config.field_spec(key)
    except ConfigError:
        return
    d = copy.deepcopy(WALKER["default"])
    config.set_dotted(d, key, value)
    cfg, msg = _load(config.config_from_dict, d)
    if _ok_alone(value, meta) is False:
        assert cfg is None and key in msg, msg


# --------------------------------------------------------------------------------------------------
# calibration specs
# --------------------------------------------------------------------------------------------------

def _load_spec_dict(scratch, d: dict):
    p = scratch / "spec.toml"
    p.write_text(_dumps(d), encoding="utf-8")
    return _load(calibrate.load_spec, p)


@given(st.data())
def test_calibration_spec_mutations(scratch, data):
    """A leaf of a shipped spec replaced, a key deleted, or an unknown key added: a valid calibration holding
    exactly the new value, or a ConfigError naming the field (missing key / unknown key for those)."""
    d = copy.deepcopy(data.draw(st.sampled_from([SPECS, SPECS_FULL]))[
        data.draw(st.sampled_from(sorted(SPECS)), label="spec")])
    _mutation(data, d, calibrate.CalibSpec, lambda: _load_spec_dict(scratch, d), _valid_calibration)


def _mutation(data, d, root, load, valid) -> None:
    """Replace a leaf of ``d``, delete a key, or add an unknown key; load; check what came back."""
    op = data.draw(st.sampled_from(["mutate", "mutate", "delete", "add"]), label="op")
    if op == "add":
        tpath, key = _unknown_key(data, d, _field_names_at(root))
        obj, msg = load()
        assert obj is None and f"unknown key '{_dotted(tpath + (key,))}'" in msg, msg
        return
    if op == "delete":
        path = _deletable(data, d, root)
        del _get(d, path[:-1])[path[-1]]
        obj, msg = load()
        note(f"deleted {_dotted(path)}: {msg}")
        _check_deleted(root, path, getattr(obj, "spec", None), msg)
        if obj is not None:
            valid(obj)
        return
    path = data.draw(st.sampled_from(_leaves(d)), label="leaf")
    _set(d, path, _value_for(data, _get(d, path)))
    obj, msg = load()
    note(f"{_dotted(path)} = {_short(_get(d, path))}: {msg}")
    f = _field_at(root, path)
    if f is not None and _ok_alone(_get(d, path), f.metadata) is False:
        assert obj is None and _dotted(path) in msg, msg
    if obj is None:
        _names_something(msg)
        return
    valid(obj)
    r = _resolve(root, obj.spec, d, path)
    if r is not None:
        _check_field(r[0].metadata, r[1], r[2])


@given(raw=_garbage(_dumps(SPECS["calibrate"]).encode()))
def test_calibration_spec_file_garbage(scratch, raw):
    """Any bytes as a calibration spec: ConfigError naming the file or a field, or a valid calibration."""
    p = scratch / "spec.toml"
    p.write_bytes(raw)
    calib, msg = _load(calibrate.load_spec, p)
    if calib is None:
        _names_something(msg)
    else:
        _valid_calibration(calib)


# --------------------------------------------------------------------------------------------------
# sweep files
# --------------------------------------------------------------------------------------------------

def _load_sweep(scratch, d: dict, as_text: bool, overrides=()):
    text = _dumps(d)
    if as_text:
        return _load(sweep.load, None, overrides, text_=text)
    p = scratch / "sweep.toml"
    p.write_text(text, encoding="utf-8")
    return _load(sweep.load, p, overrides)


@settings(max_examples=100)
@given(st.data())
def test_sweep_mutations(scratch, data):
    """A leaf of a shipped sweep replaced, a key deleted, or an unknown key added (file or text): a valid sweep
    holding exactly the new value (its walkers too, for [overrides]), or a ConfigError naming the field."""
    d = copy.deepcopy(data.draw(st.sampled_from([SWEEPS, SWEEPS_FULL]))[
        data.draw(st.sampled_from(sorted(SWEEPS)), label="sweep")])
    as_text = data.draw(st.booleans(), label="as text")

    def valid(sw):
        _valid_sweep(sw)
        _check_applied_overrides(sw)

    _mutation(data, d, sweep.SweepSpec, lambda: _load_sweep(scratch, d, as_text), valid)


@settings(max_examples=100)
@given(raw=_garbage(SMOKE.read_bytes()))
def test_sweep_file_garbage(scratch, raw):
    """Any bytes as a sweep file: ConfigError naming the file or a field, or a valid sweep."""
    p = scratch / "garbage_sweep.toml"
    p.write_bytes(raw)
    sw, msg = _load(sweep.load, p)
    if sw is None:
        _names_something(msg)
    else:
        _valid_sweep(sw)


@settings(max_examples=100)
@given(text=st.one_of(st.text(max_size=300), RANDOM_DOC.map(_dumps)))
def test_sweep_text_garbage(text):
    """Any text through ``sweep.load(text_=...)``: ConfigError or a valid sweep."""
    sw, msg = _load(sweep.load, None, text_=text)
    if sw is None:
        _names_something(msg)
    else:
        _valid_sweep(sw)


_sweep_keys = st.sampled_from(sorted({_dotted(p) for p in _leaves(SWEEPS["smoke"])} |
                                     {"steady.strides", "engine.unroll", "recovery.strides", "acceptance.phase",
                                      "method", "title", "axis", "variant", "overrides", "overrides.x",
                                      "steady.settle_s.x", "title.x", "modes.x"}))
SMOKE_FULL = SWEEPS_FULL["smoke"]
SMOKE_KEYS = [_dotted(p) for p in _leaves(SMOKE_FULL) if all(isinstance(x, str) for x in p) and
              p[0] not in ("overrides", "config", "timing_pct", "magnitude_N", "modes")]
SWEEP_SETS = st.one_of(st.builds(lambda k, v: f"{k}={v}", _sweep_keys | _override_keys, _override_values), OVERRIDES,
                       _near_items(SMOKE_FULL, SMOKE_KEYS))


@settings(max_examples=100)
@given(item=SWEEP_SETS)
def test_set_overrides_on_sweeps(item):
    """``sweep.load(path, [KEY=VALUE])``: ConfigError, or a sweep holding exactly the value (a sweep key in the
    spec, a walker key in every walker)."""
    sw, msg = _load(sweep.load, SMOKE, [item])
    note(f"{item!r:.200}: {msg}")
    if sw is None:
        _names_something(msg, item.split("=")[0].strip())
        return
    _valid_sweep(sw)
    _check_applied_overrides(sw)
    key, value = config.parse_override(item)
    parts = tuple(key.split("."))
    if parts[0] in _fields(sweep.SweepSpec):
        raw = value
        for p in reversed(parts):
            raw = {p: raw}
        r = _resolve(sweep.SweepSpec, sw.spec, raw, parts)
        if r is not None:
            _check_field(r[0].metadata, r[1], r[2])
    else:
        meta = config.field_spec(key)
        for cfg in sw.variants:
            _check_field(meta, _get_attr(cfg, key), value)


@given(grid=_grid_dicts(), lo=st.sampled_from([0, -1e4, -1e12]), max_len=st.sampled_from([50, 100000]))
def test_ranges_expand_exactly_or_are_refused(grid, lo, max_len):
    """{ start, stop, step }: ConfigError naming the field, or start + k step up to stop, strictly increasing."""
    meta = {"kind": "grid", "lo": lo, "hi": -lo or 100, "unit": "", "max_len": max_len}
    got, msg = _load(schema.check_value, "timing_pct", grid, meta)
    if got is None:
        assert "timing_pct" in msg, msg
    else:
        assert 1 <= len(got) <= max_len
        _check_field(meta, got, grid)


@given(name=st.one_of(st.sampled_from(ODD_STRINGS), st.text(max_size=30),
                      st.builds(lambda n, s: "d" * n + s, st.integers(200, 5000), st.sampled_from(["", ".toml", "/x"]))))
def test_config_and_sweep_names_resolve_or_are_config_errors(name):
    """Any name for a walker config or a sweep: a file that exists, or a ConfigError (never an OSError)."""
    for fn in (config.resolve_config, sweep.resolve_sweep):
        path, msg = _load(fn, name)
        if path is None:
            assert "not found" in msg or "no such file" in msg or "config = " in msg, msg
        else:
            assert Path(path).is_file()


# --------------------------------------------------------------------------------------------------
# CLI option types
# --------------------------------------------------------------------------------------------------

CLI_METAS = [
    {"kind": "number", "lo": 0, "hi": 3600, "unit": "s", "lo_open": True},
    {"kind": "number", "lo": -10000, "hi": 10000, "unit": "N"},
    {"kind": "integer", "lo": 1, "hi": 100000},
    {"kind": "integer", "lo": 0, "hi": 4096},
    {"kind": "flag"},
]


@given(text=_override_values | st.text(max_size=30), meta=st.sampled_from(CLI_METAS))
def test_cli_option_types(text, meta):
    """A CLI option's type either returns a valid value or raises ArgumentTypeError naming the option
    (argparse turns that into exit 2); never anything else."""
    conv = schema.arg_type(meta, "--opt")
    try:
        v = conv(text)
    except argparse.ArgumentTypeError as exc:
        assert "--opt" in str(exc)
        return
    assert _ok_alone(v, meta)
    _check_field(meta, v, schema.parse_value(text))


@given(text=st.one_of(st.text(max_size=30), st.sampled_from(["1-8", "1,3,5", "0", "8-1", "1-1001", "-1", "1--2",
                                                            "1,1", "2147483648", "9" * 5000, "1-", "-", ",", ""]),
                      st.builds(lambda a, b: f"{a}-{b}", st.integers(-5, 2 ** 31 + 5), st.integers(-5, 2 ** 31 + 5))))
def test_cli_seeds(text):
    """``calibrate --seeds``: distinct seeds in [0, 2^31), or a ConfigError naming --seeds."""
    seeds, msg = _load(calibrate.parse_seeds, text, 0)
    if seeds is None:
        assert "--seeds" in msg
    else:
        assert seeds and len(set(seeds)) == len(seeds) and all(type(k) is int and 0 <= k < 2 ** 31 for k in seeds)


# --------------------------------------------------------------------------------------------------
# the failure classes that were reported (each fails if its bug comes back)
# --------------------------------------------------------------------------------------------------

BINARY = b"\xff\xfe\x00garbage\x80\x81"


def _error(fn, *args, **kw) -> str:
    with pytest.raises(ConfigError) as exc:
        fn(*args, **kw)
    return str(exc.value)


@pytest.mark.parametrize("loader", [config.load_config, calibrate.load_spec, sweep.load],
                         ids=["config", "spec", "sweep"])
def test_binary_file_is_not_utf8_text(tmp_path, loader):
    p = tmp_path / "bin.toml"
    p.write_bytes(BINARY)
    msg = _error(loader, p)
    assert "not a UTF-8 text file" in msg and str(p) in msg


@pytest.mark.parametrize("loader", [config.load_config, calibrate.load_spec, sweep.load],
                         ids=["config", "spec", "sweep"])
def test_deeply_nested_toml_is_invalid_toml(tmp_path, loader):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 5000 + "]" * 5000)
    assert "invalid TOML" in _error(loader, p)


def test_utf8_bom_and_crlf_are_accepted(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + WALKER_FILES[0].read_bytes().replace(b"\n", b"\r\n"))
    assert config.load_config(p) == config.load_config(WALKER_FILES[0])


@pytest.mark.parametrize("key,fragment", [
    ("body.mass_kg", "allowed range is [10, 200] kg"),
    ("reference.n_harmonics", "must be an integer in [1, 30]"),
])
@pytest.mark.parametrize("digits", [400, 5000])
def test_huge_integer_is_out_of_range(tmp_path, key, fragment, digits):
    """A 400-digit integer (and one too long to print: 5000 digits) for a float and an int field."""
    d = copy.deepcopy(WALKER["default"])
    config.set_dotted(d, key, 10 ** digits)
    msg = _error(config.config_from_dict, d)
    assert key in msg and fragment in msg and len(msg) < 300
    if digits == 400:  # and from a file
        p = tmp_path / "big.toml"
        p.write_text(config.dumps_toml(d))
        msg = _error(config.load_config, p)
        assert key in msg and fragment in msg


def _spec_error(tmp_path, **changes) -> str:
    d = copy.deepcopy(SPECS["calibrate"])
    for k, v in changes.items():
        if v is MISSING:
            d.pop(k, None)
        else:
            d[k] = v
    p = tmp_path / "spec.toml"
    p.write_text(_dumps(d))
    return _error(calibrate.load_spec, p)


@pytest.mark.parametrize("changes,fragment", [
    ({"seed": 1.7}, "seed = 1.7: must be an integer in [0, 2147483647] (not rounded)"),
    ({"population": 512.9}, "population = 512.9: must be an integer in [4, 100000] (not rounded)"),
    ({"population": 10 ** 400}, "must be an integer in [4, 100000]"),
    ({"horizons_s": math.nan}, "horizons_s = nan: must be a list of numbers"),
    ({"horizons_s": math.inf}, "horizons_s = inf: must be a list of numbers"),
    ({"horizons_s": 1e9}, "horizons_s = 1000000000.0: must be a list of numbers"),
    ({"horizons_s": "long"}, "horizons_s = 'long': must be a list of numbers"),
    ({"horizons_s": [3.0, "x"]}, "horizons_s[1] = 'x': must be a number in [0, 3600] s"),
    ({"horizons_s": [3.0, math.nan]}, "horizons_s[1] = nan: must be a finite number"),
    ({"horizons_s": [3.0, 1e9]}, "horizons_s[1] = 1000000000.0: allowed range is [0, 3600] s"),
    ({"horizons_s": [0.0, 3.0]}, "horizons_s = [0.0, 3.0]: each must be > 0 s"),
    ({"base_config": 5}, "base_config = 5: must be a non-empty string"),
    ({"objective": "x"}, "[objective] must be a table"),
    ({"objective": {"targets": [1, 2]}}, "[objective.targets] must be a table of key = value pairs"),
    ({"overrides": "x"}, "[overrides] must be a table of key = value pairs"),
    ({"param": {"key": "controller.sigma", "kind": "set", "lo": 1.0, "hi": 2.0}},
     "param must be an array of tables ([[param]])"),
    ({"param": ["a", "b"]}, "param must be an array of tables ([[param]])"),
    ({"param": [{"keys": "abc", "kind": "set", "lo": 1.0, "hi": 2.0}]},
     "param[0].keys = 'abc': must be a list of strings"),
])
def test_calibration_spec_wrong_types_name_the_field(tmp_path, changes, fragment):
    msg = _spec_error(tmp_path, **changes)
    assert fragment in msg
    assert "unknown key 'a'" not in msg


@pytest.mark.parametrize("changes,fragment", [
    ({"sim.record_interval_s": 0.0052}, "sim.record_interval_s = 0.0052 s: must be a whole number of steps"),
    ({"outcome.stall_window_s": 0.0002}, "outcome.stall_window_s = 0.0002 s: must be a whole number of steps"),
    ({"outcome.stall_window_s": 1e-10}, "outcome.stall_window_s = 1e-10 s"),
    ({"ground.contact_on_N": 600.0}, "ground.contact_on_N = 600.0 N: must be below the body weight"),
    ({"outcome.min_hip_height_m": 1.2}, "outcome.min_hip_height_m = 1.2 m: must be below the standing hip height"),
    ({"ground.heel_x_m": 0.05}, "ground.heel_x_m = 0.05 m: the heel point must not be in front of the ankle"),
    ({"ground.heel_x_m": -0.3}, "ground.heel_x_m + sole_length_m = -0.1100 m: the toe point must not be behind"),
    ({"body.gravity_m_s2": 0}, "body.gravity_m_s2 = 0.0: allowed range is (0, 20] m/s^2"),
    # a time off the step grid by a fraction of a step is refused, however many steps it spans
    ({"walk.settle_s": 100.00005}, "walk.settle_s = 100.00005 s: must be a whole number of steps"),
    ({"sim.dt_s": 2e-5, "sim.record_interval_s": 0.2, "walk.settle_s": 50.000003},
     "walk.settle_s = 50.000003 s: must be a whole number of steps"),
])
def test_walker_cross_checks_name_the_field(changes, fragment):
    d = copy.deepcopy(WALKER["default"])
    for k, v in changes.items():
        config.set_dotted(d, k, v)
    assert fragment in _error(config.config_from_dict, d)


@pytest.mark.parametrize("grid,fragment", [
    ({"start": 0, "stop": 50, "step": 5e-324}, "timing_pct: inf values, more than the 100000 allowed"),
    ({"start": 0, "stop": 50, "step": 1e-300}, "more than the 100000 allowed"),
])
def test_grid_with_a_vanishing_step_is_refused(grid, fragment):
    """No OverflowError from round(inf)."""
    text = SMOKE.read_text().replace("timing_pct = [0, 50]", f"timing_pct = {_toml_value(grid)}")
    assert fragment in _error(sweep.load, text_=text)


@pytest.mark.parametrize("grid,values", [
    ({"start": 0, "stop": 1e-9, "step": 1e-10}, tuple(i * 1e-10 for i in range(11))),
    ({"start": 1 / 3, "stop": 1 / 3 + 2, "step": 1}, (1 / 3, 4 / 3, 7 / 3)),
    ({"start": 0, "stop": 0.9, "step": 0.1}, (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)),
    ({"start": -30, "stop": 30, "step": 10}, (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)),
])
def test_grid_values_are_start_plus_k_step_not_rounded(grid, values):
    """A range is start + k step as written: not rounded to 9 decimals (which collapsed a 1e-10 step into
    repeated values and moved a start of 1/3)."""
    meta = {"kind": "grid", "lo": -1e4, "hi": 1e4, "unit": "", "max_len": 1000}
    got = schema.check_value("x", grid, meta)
    assert len(got) == len(values) and all(abs(g - v) <= 1e-15 * max(1, abs(v)) for g, v in zip(got, values))
    assert all(b > a for a, b in zip(got, got[1:]))
    assert got[0] == float(grid["start"])


def test_names_too_long_for_the_os_are_config_errors(tmp_path):
    """A config, base_config or sweep name longer than a file name may be is 'not found', not an OSError."""
    long = "a" * 3000
    text = SMOKE.read_text().replace('config = "default"', f'config = "{long}"')
    assert "no such file" in _error(sweep.load, text_=text)
    assert "no such file" in _error(sweep.load, text_=text.replace(long, long + ".toml"))
    assert "sweep file not found" in _error(sweep.load, long)
    assert "no such file" in _spec_error(tmp_path, base_config=long + ".toml")
    assert "walker config" in _error(config.load_config, tmp_path / (long + ".toml"))


@pytest.mark.parametrize("argv,fragment", [
    (["walk", "--config", "{bin}"], "not a UTF-8 text file"),
    (["walk", "--config", "{dir}"], "not a file"),
    (["walk", "--set", "body.mass_kg=" + "1" * 400], "body.mass_kg"),
    (["walk", "--set", "reference.n_harmonics=8.5"], "reference.n_harmonics = 8.5: must be an integer"),
    (["walk", "--set", "controller.kapa=5"], "did you mean 'kappa'"),
    (["walk", "--set", "controller.kappa"], "expected KEY=VALUE"),
    (["sweep", "{bin}", "--out", "{out}"], "not a UTF-8 text file"),
    (["sweep", "smoke", "--out", "{out}", "--set", "horizon_s=nan"], "horizon_s = nan: must be a finite number"),
    (["calibrate", "{bin}", "--out", "{out}"], "not a UTF-8 text file"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, argv, fragment):
    """The CLI turns every ConfigError into exit 2 with 'mjx-walker: error: ...' (nothing is simulated)."""
    (tmp_path / "bin.toml").write_bytes(BINARY)
    argv = [a.format(bin=tmp_path / "bin.toml", dir=tmp_path, out=tmp_path / "out") for a in argv]
    assert cli.main([*argv, "--precision", "float64"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mjx-walker: error: ") and fragment in err, err


@pytest.mark.parametrize("argv", [["walk", "--seconds", "nan"], ["walk", "--seconds", "1" * 400],
                                  ["walk", "--reset", "sometimes"], ["sweep", "smoke", "--out", "x",
                                                                     "--num-processes", "2.5"]])
def test_cli_bad_options_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        cli.main([*argv, "--precision", "float64"])
    assert exc.value.code == 2
    assert argv[-2] in capsys.readouterr().err
