"""Typed, validated configuration: TOML -> frozen dataclasses.

Every physical parameter of the walker lives in a TOML file under ``configs/``; nothing numeric is
hard-coded in the model modules. The TOML tables mirror the dataclass tree (``[body]``, ``[joints]``,
``[ground]``, ``[muscles.IL]`` ...). Loading checks every key: an unknown key is an error with a
did-you-mean suggestion, a missing key is an error, and a value outside its allowed range is an error
that names the field, the value and the range. Nothing is clamped silently.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

MUSCLES = ("IL", "GM", "VA", "BFS", "TA", "SO", "RF", "BFL", "GC")
"""Muscle order used by every array of shape (9,) (paper Sec. 2.2)."""
JOINTS = ("hip", "knee", "ankle")
RESET_MODES = ("none", "contact", "off", "both")
"""Reset mode names; the integer code is the index (bit 0: contact, bit 1: foot-off)."""


class ConfigError(ValueError):
    """A configuration value or key is invalid; the message names the field."""


def _f(lo: float, hi: float, unit: str = "", doc: str = "", lo_open: bool = False) -> Any:
    return dataclasses.field(metadata={"lo": lo, "hi": hi, "unit": unit, "doc": doc, "lo_open": lo_open})


@dataclasses.dataclass(frozen=True)
class BodyConfig:
    """Skeleton (paper Sec. 2.1). Lengths in m, masses as fractions of ``mass_kg``."""

    mass_kg: float = _f(10, 200, "kg", "whole-body mass M")
    gravity_m_s2: float = _f(0, 20, "m/s^2")
    hat_length_m: float = _f(0.1, 1.5, "m", "hip to shoulder")
    thigh_length_m: float = _f(0.1, 1.0, "m", "hip to knee")
    shank_length_m: float = _f(0.1, 1.0, "m", "knee to ankle")
    ankle_height_m: float = _f(0.01, 0.3, "m", "ankle joint above the sole line")
    hat_mass_fraction: float = _f(0, 1, "", "", True)
    thigh_mass_fraction: float = _f(0, 1, "", "", True)
    shank_mass_fraction: float = _f(0, 1, "", "", True)
    foot_mass_fraction: float = _f(0, 1, "", "", True)
    hat_com_fraction: float = _f(0, 1, "", "COM distance from the hip / hat_length")
    thigh_com_fraction: float = _f(0, 1, "", "COM distance from the hip / thigh_length")
    shank_com_fraction: float = _f(0, 1, "", "COM distance from the knee / shank_length")
    hat_gyration_fraction: float = _f(0, 1, "", "radius of gyration about the COM / hat_length", True)
    thigh_gyration_fraction: float = _f(0, 1, "", "", True)
    shank_gyration_fraction: float = _f(0, 1, "", "", True)
    foot_gyration_m: float = _f(0, 0.5, "m", "foot radius of gyration about its COM", True)
    foot_com_forward_m: float = _f(-0.2, 0.3, "m", "foot COM ahead of the ankle")
    foot_com_below_m: float = _f(0, 0.2, "m", "foot COM below the ankle")


@dataclasses.dataclass(frozen=True)
class JointsConfig:
    """Pin joints with linear viscosity (Sec. 2.1) and the neutral angles of eq. (1)."""

    viscosity_hip_Nms: float = _f(0, 100, "N m s/rad")
    viscosity_knee_Nms: float = _f(0, 100, "N m s/rad")
    viscosity_ankle_Nms: float = _f(0, 100, "N m s/rad")
    neutral_hip_rad: float = _f(-1.5, 1.5, "rad")
    neutral_knee_rad: float = _f(-2.5, 0.5, "rad")
    neutral_ankle_rad: float = _f(-1.5, 1.5, "rad")


@dataclasses.dataclass(frozen=True)
class GroundConfig:
    """Linear spring-damper ground, 4 points per sole (Sec. 2.1)."""

    sole_length_m: float = _f(0.05, 0.4, "m", "heel to 5th-metatarsal head", True)
    heel_x_m: float = _f(-0.3, 0.1, "m", "heel point ahead of the ankle (negative: behind)")
    inset_m: float = _f(0, 0.2, "m", "inner points' distance from heel and toe")
    kx_N_m: float = _f(0, 1e7, "N/m", "horizontal stiffness per point")
    cx_Ns_m: float = _f(0, 1e6, "N s/m")
    kz_N_m: float = _f(0, 1e7, "N/m", "vertical stiffness per point", True)
    cz_Ns_m: float = _f(0, 1e6, "N s/m")
    contact_on_N: float = _f(0, 1000, "N", "foot vertical force above which the foot is in contact")
    contact_off_N: float = _f(0, 1000, "N", "foot vertical force below which the foot has left the ground")


@dataclasses.dataclass(frozen=True)
class MuscleConfig:
    """One Hill-type muscle with constant moment arms (eqs. 1-3). Arms are magnitudes (>= 0)."""

    f_max_N: float = _f(0, 1e5, "N", "maximum CE force F-bar", True)
    l_bar_m: float = _f(0, 5, "m", "muscle length at the neutral posture L-bar", True)
    arm_hip_m: float = _f(0, 0.5, "m")
    arm_knee_m: float = _f(0, 0.5, "m")
    arm_ankle_m: float = _f(0, 0.5, "m")
    k_pe_N: float = _f(0, 1e5, "N", "PE coefficient k_PE of eq. (2)")
    c_pd_Ns_m: float = _f(0, 1e5, "N s/m", "PD coefficient c_PD of eq. (2)")


@dataclasses.dataclass(frozen=True)
class MusclesConfig:
    v_max_m_s: float = _f(0, 100, "m/s", "maximum contractile velocity (eta = dL/dt / v_max)", True)
    IL: MuscleConfig = None  # type: ignore[assignment]
    GM: MuscleConfig = None  # type: ignore[assignment]
    VA: MuscleConfig = None  # type: ignore[assignment]
    BFS: MuscleConfig = None  # type: ignore[assignment]
    TA: MuscleConfig = None  # type: ignore[assignment]
    SO: MuscleConfig = None  # type: ignore[assignment]
    RF: MuscleConfig = None  # type: ignore[assignment]
    BFL: MuscleConfig = None  # type: ignore[assignment]
    GC: MuscleConfig = None  # type: ignore[assignment]


@dataclasses.dataclass(frozen=True)
class CpgConfig:
    """Rhythm generator: eqs. (4), (6), (7)."""

    omega_rad_s: float = _f(0, 100, "rad/s", "basic rhythm", True)
    k_delta: float = _f(0, 100, "1/s", "interlimb coupling K_Delta")
    k_hat: float = _f(0, 1000, "1/s", "catch-up gain K_hat of eq. (7)")
    phi_cont_rad: float = _f(0, 2 * math.pi, "rad", "phase set at foot contact")
    duty_factor: float = _f(0, 1, "", "phi_off = duty_factor * 2 pi", True)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Pattern formation, eq. (5)."""

    kappa: float = _f(0, 1e4, "", "length gain")
    sigma: float = _f(0, 1e3, "", "velocity gain")


@dataclasses.dataclass(frozen=True)
class ReferenceConfig:
    """Desired joint angles from Winter's Appendix A trial, as a Fourier series of phase.

    theta*_j(phi) = mean_j + offset_j + scale_j * (f_j(phi - 2 pi shift_j) - mean_j)
    """

    n_harmonics: int = _f(1, 30, "", "Fourier harmonics")
    hip_source: str = dataclasses.field(metadata={"choices": ("thigh", "winter_hip")})
    offset_hip_rad: float = _f(-0.5, 0.5, "rad")
    offset_knee_rad: float = _f(-0.5, 0.5, "rad")
    offset_ankle_rad: float = _f(-0.5, 0.5, "rad")
    scale_hip: float = _f(0, 3, "")
    scale_knee: float = _f(0, 3, "")
    scale_ankle: float = _f(0, 3, "")
    shift_hip_cycle: float = _f(-0.5, 0.5, "cycle", "phase lag of the reference")
    shift_knee_cycle: float = _f(-0.5, 0.5, "cycle")
    shift_ankle_cycle: float = _f(-0.5, 0.5, "cycle")


@dataclasses.dataclass(frozen=True)
class InitConfig:
    """Initial state: both legs on the reference posture at phase phi0 (right) and phi0 + pi (left)."""

    phase_cycle: float = _f(0, 1, "cycle", "initial right-leg phase / 2 pi")
    root_vx_m_s: float = _f(-5, 5, "m/s", "initial forward speed of the hip")
    root_vz_m_s: float = _f(-5, 5, "m/s")
    hat_pitch_rad: float = _f(-1, 1, "rad", "HAT pitch, anticlockwise (backward lean) positive")
    height_offset_m: float = _f(-0.05, 0.2, "m", "lowest sole point above ground (negative: penetrating)")
    joint_velocity_scale: float = _f(0, 2, "", "initial joint velocities = scale * reference velocities")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    dt_s: float = _f(1e-5, 5e-3, "s", "integration step", True)
    integrator: str = dataclasses.field(metadata={"choices": ("euler",)})
    """Semi-implicit Euler (joint viscosity implicit); ground and muscle forces are explicit."""
    record_interval_s: float = _f(1e-4, 1, "s", "trajectory sample interval", True)


@dataclasses.dataclass(frozen=True)
class OutcomeConfig:
    """Per-case outcome rules, evaluated inside the jitted step and latched."""

    min_hip_height_m: float = _f(0, 2, "m", "fall: hip joint below this height")
    max_hat_pitch_rad: float = _f(0, 3.2, "rad", "fall: |HAT pitch| above this", True)
    max_abs_qvel: float = _f(0, 1e6, "m/s or rad/s", "unstable: any |qvel| above this", True)
    stall_window_s: float = _f(0, 100, "s", "stall rule window (0 disables)")
    stall_min_progress_m: float = _f(0, 100, "m", "stalled: hip moved less than this in a window")


@dataclasses.dataclass(frozen=True)
class WalkConfig:
    """The ``walk`` protocol."""

    settle_s: float = _f(0, 600, "s", "settling without reset before a reset mode is switched on")
    steady_cycles: int = _f(1, 1000, "", "cycles at the end of a run used for steady-gait metrics")


@dataclasses.dataclass(frozen=True)
class WalkerConfig:
    body: BodyConfig
    joints: JointsConfig
    ground: GroundConfig
    muscles: MusclesConfig
    cpg: CpgConfig
    controller: ControllerConfig
    reference: ReferenceConfig
    init: InitConfig
    sim: SimConfig
    outcome: OutcomeConfig
    walk: WalkConfig

    def muscle(self, name: str) -> MuscleConfig:
        return getattr(self.muscles, name)


def _check_value(path: str, value: Any, meta: Mapping[str, Any], ftype: Any) -> Any:
    if "choices" in meta:
        if not isinstance(value, str) or value not in meta["choices"]:
            raise ConfigError(f"{path} = {value!r}: must be one of {', '.join(meta['choices'])}")
        return value
    is_int = ftype in (int, "int")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path} = {value!r}: must be a number")
    if not math.isfinite(value):
        raise ConfigError(f"{path} = {value!r}: must be finite")
    if is_int:
        if float(value) != int(value):
            raise ConfigError(f"{path} = {value!r}: must be an integer")
        value = int(value)
    else:
        value = float(value)
    lo, hi = meta["lo"], meta["hi"]
    if not math.isfinite(value):
        raise ConfigError(f"{path} = {value!r}: must be finite")
    bad_lo = value <= lo if meta.get("lo_open") else value < lo
    if bad_lo or value > hi:
        left = "(" if meta.get("lo_open") else "["
        unit = f" {meta['unit']}" if meta.get("unit") else ""
        raise ConfigError(f"{path} = {value}: allowed range is {left}{lo}, {hi}]{unit}")
    return value


def _build(cls: type, table: Mapping[str, Any], path: str) -> Any:
    if not isinstance(table, Mapping):
        raise ConfigError(f"[{path}] must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in fields:
            near = difflib.get_close_matches(key, fields, n=1)
            hint = f"; did you mean '{near[0]}'?" if near else ""
            raise ConfigError(f"unknown key '{path + '.' if path else ''}{key}'{hint}")
    kwargs = {}
    for name, f in fields.items():
        full = f"{path}.{name}" if path else name
        if name not in table:
            raise ConfigError(f"missing key '{full}'")
        value = table[name]
        sub = _SUBTABLES.get((cls, name))
        if sub is not None:
            kwargs[name] = _build(sub, value, full)
        else:
            kwargs[name] = _check_value(full, value, f.metadata, f.type)
    return cls(**kwargs)


_SUBTABLES = {(WalkerConfig, "body"): BodyConfig, (WalkerConfig, "joints"): JointsConfig,
              (WalkerConfig, "ground"): GroundConfig, (WalkerConfig, "muscles"): MusclesConfig,
              (WalkerConfig, "cpg"): CpgConfig, (WalkerConfig, "controller"): ControllerConfig,
              (WalkerConfig, "reference"): ReferenceConfig, (WalkerConfig, "init"): InitConfig,
              (WalkerConfig, "sim"): SimConfig, (WalkerConfig, "outcome"): OutcomeConfig,
              (WalkerConfig, "walk"): WalkConfig}
_SUBTABLES.update({(MusclesConfig, m): MuscleConfig for m in MUSCLES})


def _cross_checks(cfg: WalkerConfig) -> None:
    b = cfg.body
    total = b.hat_mass_fraction + 2 * (b.thigh_mass_fraction + b.shank_mass_fraction + b.foot_mass_fraction)
    if abs(total - 1.0) > 1e-3:
        raise ConfigError(f"body mass fractions sum to {total:.4f}: hat + 2*(thigh+shank+foot) must be 1 (+-1e-3)")
    g = cfg.ground
    if 2 * g.inset_m >= g.sole_length_m:
        raise ConfigError(f"ground.inset_m = {g.inset_m}: must be below sole_length_m / 2 = {g.sole_length_m / 2}")
    if g.contact_off_N > g.contact_on_N:
        raise ConfigError(f"ground.contact_off_N = {g.contact_off_N}: must be <= contact_on_N = {g.contact_on_N}")
    if cfg.sim.record_interval_s < cfg.sim.dt_s:
        raise ConfigError(f"sim.record_interval_s = {cfg.sim.record_interval_s}: must be >= sim.dt_s = {cfg.sim.dt_s}")


def config_from_dict(data: Mapping[str, Any]) -> WalkerConfig:
    """Validate a nested mapping (as parsed from TOML) into a :class:`WalkerConfig`."""
    cfg = _build(WalkerConfig, data, "")
    _cross_checks(cfg)
    return cfg


def set_dotted(data: dict, key: str, value: Any) -> None:
    """Set ``data['a']['b']['c'] = value`` for ``key = 'a.b.c'``; the path must exist."""
    parts = key.split(".")
    node = data
    for i, p in enumerate(parts[:-1]):
        if not isinstance(node, dict) or p not in node:
            raise ConfigError(f"unknown key '{'.'.join(parts[:i + 1])}' in override '{key}'")
        node = node[p]
    if not isinstance(node, dict) or parts[-1] not in node:
        near = difflib.get_close_matches(parts[-1], node if isinstance(node, dict) else [], n=1)
        hint = f"; did you mean '{near[0]}'?" if near else ""
        raise ConfigError(f"unknown key '{key}'{hint}")
    node[parts[-1]] = value


def get_dotted(data: Mapping, key: str) -> Any:
    """``data['a']['b']['c']`` for ``key = 'a.b.c'``; a missing path is a ConfigError naming it."""
    node: Any = data
    for i, part in enumerate(key.split(".")):
        if not isinstance(node, Mapping) or part not in node:
            raise ConfigError(f"unknown key '{'.'.join(key.split('.')[:i + 1])}'")
        node = node[part]
    return node


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``a.b=value`` (value as a TOML value, or a bare string)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}': expected KEY=VALUE")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def load_dict(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc


def load_config(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> WalkerConfig:
    """Load and validate a walker config; ``None`` loads the packaged default."""
    data = load_dict(default_config_path() if path is None else path)
    for k, v in (overrides or {}).items():
        set_dotted(data, k, v)
    return config_from_dict(data)


def config_to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def dumps_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    """Write a nested mapping of scalars as TOML (enough for our configs)."""
    scalars, tables = [], []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        else:
            scalars.append(f"{k} = {_toml_scalar(v)}")
    out = []
    if prefix and scalars:
        out.append(f"[{prefix}]")
    out.extend(scalars)
    if scalars:
        out.append("")
    for k, v in tables:
        out.append(dumps_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out)


def _toml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v)} to TOML")


def default_config_path() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here / "configs" / "default.toml", here.parent / "configs" / "default.toml"):
        if cand.is_file():
            return cand
    raise ConfigError("default config not found (expected configs/default.toml)")
