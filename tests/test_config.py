"""Config loading and validation: every key checked, nothing clamped silently."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path
import tomllib

import pytest

from mjx_walker.model import muscles
from mjx_walker.config import walker_config as config
from mjx_walker.config.walker_config import ConfigError


@pytest.fixture(scope="module")
def raw(default_config_path):
    """The default config as a plain nested dict (copy it before mutating)."""
    return config.load_dict(default_config_path)


@pytest.fixture
def data(raw):
    return copy.deepcopy(raw)


def _error(data) -> str:
    with pytest.raises(ConfigError) as exc:
        config.config_from_dict(data)
    return str(exc.value)


CALIBRATED = ["default.toml", "robust.toml"] + [f"ensemble/{p.name}" for p in
                                                 sorted((Path(__file__).resolve().parents[1] / "configs" / "ensemble").glob("*.toml"))]


def test_the_ensemble_has_at_least_eight_walkers():
    assert len([n for n in CALIBRATED if n.startswith("ensemble/")]) >= 8


def _assert_keeps_papers_rhythm_ground_and_joints(cfg):
    """The paper's stated values every shipped walker keeps: omega, K_Delta, K_hat, the ground's
    coefficients and the joint viscosities."""
    assert cfg.cpg.omega_rad_s == pytest.approx(2 * math.pi)
    assert (cfg.cpg.k_delta, cfg.cpg.k_hat) == (1.0, 10.0)
    assert (cfg.ground.kz_N_m, cfg.ground.cz_Ns_m, cfg.ground.kx_N_m, cfg.ground.cx_Ns_m) == (2.5e4, 5e2, 5e3, 1e2)
    assert (cfg.joints.viscosity_hip_Nms, cfg.joints.viscosity_knee_Nms, cfg.joints.viscosity_ankle_Nms) == (
        1.09, 3.17, 0.943)


HUMAN = ["human_nodelay.toml"] + [f"human_ensemble/{p.name}" for p in
                          sorted((Path(__file__).resolve().parents[1] / "configs" / "human_ensemble").glob("*.toml"))]


@pytest.mark.parametrize("name", HUMAN)
def test_human_walkers_have_the_human_settings_and_keep_the_rest_of_the_paper(default_config_path, name):
    """The human walkers (docs/deviations.md, "The human walker"): stick/slip ground 0.9 / 0.8, activation
    dynamics 10 / 40 ms and a 20 ms contact delay; the paper's omega, K_Delta, K_hat, ground coefficients and
    joint viscosities; kappa moved with F-bar so the paper's ankle gains stay within 15 % (the human walker) or
    40 % (the ensemble), their ratios the paper's."""
    cfg = config.load_config(default_config_path.parent / name)
    assert cfg.ground.friction == (0.9, 0.8) and cfg.ground.mu == 0.0
    assert (cfg.activation.dynamics, cfg.activation.tau_rise_ms, cfg.activation.tau_fall_ms) == (True, 10.0, 40.0)
    assert cfg.delays.contact_ms == 20.0
    _assert_keeps_papers_rhythm_ground_and_joints(cfg)
    assert 60.0 <= cfg.controller.kappa < 190.0
    g = muscles.ankle_gains(cfg)
    # kappa is searched, so the gains scale with it (kappa 83 in human_nodelay.toml: x0.88; the ensemble's
    # kappa 67-120: x0.7-1.3; both listed deviations); F-bar and L-bar moved together keep their ratio
    tol = 0.15 if name == "human_nodelay.toml" else 0.40
    for key, paper in (("flexion_double", 1.9), ("extension_double", 7.4), ("flexion_single", 0.95),
                       ("extension_single", 3.7)):
        assert abs(g[key] / paper - 1) < tol, (name, key, g[key])
    assert g["extension_double"] / g["flexion_double"] == pytest.approx(7.4 / 1.9, rel=0.03)


DELAY_WALKERS = ["human.toml"] + [f"human_delays/{p.name}" for p in
                                  sorted((Path(__file__).resolve().parents[1] / "configs" / "human_delays").glob("*.toml"))]


def test_the_delay_ensemble_is_shipped():
    assert len(DELAY_WALKERS) >= 4


@pytest.mark.parametrize("name", DELAY_WALKERS)
def test_the_human_walker_carries_every_human_ingredient_and_keeps_the_papers_rhythm(default_config_path, name):
    """configs/human.toml and the walkers of configs/human_delays/ (docs/deviations.md): stick/slip 0.9 / 0.8,
    activation dynamics 10 / 40 ms, Geyer & Herr's per-loop delays 5 / 10 / 20 ms (hip / knee / ankle, the whole
    loop: no separate proprioceptive or motor delay) and a 20 ms contact delay, with the feedforward pattern and
    the trunk-pitch term that carry them; the paper's omega, K_Delta, K_hat, ground coefficients and joint
    viscosities."""
    cfg = config.load_config(default_config_path.parent / name)
    assert cfg.ground.friction == (0.9, 0.8) and cfg.ground.mu == 0.0
    assert (cfg.activation.dynamics, cfg.activation.tau_rise_ms, cfg.activation.tau_fall_ms) == (True, 10.0, 40.0)
    d = cfg.delays
    assert (d.hip_loop_ms, d.knee_loop_ms, d.ankle_loop_ms, d.contact_ms) == (5.0, 10.0, 20.0, 20.0)
    assert (d.proprioceptive_ms, d.motor_ms) == (0.0, 0.0)
    assert cfg.trunk.feedback and cfg.trunk.kp > 0 and cfg.feedforward.harmonics > 0 and 0 < cfg.feedforward.share < 1
    _assert_keeps_papers_rhythm_ground_and_joints(cfg)


@pytest.mark.parametrize("name", CALIBRATED + ["substitute_gains.toml", "substitute.toml"])
def test_shipped_configs_keep_the_papers_values(default_config_path, name):
    """Every shipped walker validates, with the paper's values where the paper gives them (sigma is
    calibrated in the default, the robust walker and the ensemble: a listed deviation)."""
    cfg = config.load_config(default_config_path.parent / name)
    assert isinstance(cfg, config.WalkerConfig)
    assert cfg.body.mass_kg == 56.7
    _assert_keeps_papers_rhythm_ground_and_joints(cfg)
    assert cfg.controller.kappa == 190.0
    assert cfg.controller.sigma == 8.0 or name in CALIBRATED
    assert cfg.joints.neutral_knee_rad == -0.52
    assert [cfg.muscle(m).f_max_N > 0 for m in config.MUSCLES] == [True] * 9
    assert isinstance(cfg.reference.n_harmonics, int)
    if name != "substitute.toml":  # the raw substitutes are what the gain statement corrects
        g = muscles.ankle_gains(cfg)
        for key, paper in (("flexion_double", 1.9), ("extension_double", 7.4), ("flexion_single", 0.95),
                           ("extension_single", 3.7)):
            assert abs(g[key] / paper - 1) < 0.10, (name, key, g[key])
    # the packaged-default lookup finds the default file
    if name == "default.toml":
        assert config.load_config(None) == cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.body.mass_kg = 1.0  # type: ignore[misc]


def test_dict_round_trip(cfg):
    """config -> dict -> TOML text -> config reproduces the config exactly."""
    text = config.dumps_toml(config.config_to_dict(cfg))
    assert config.config_from_dict(tomllib.loads(text)) == cfg


def test_unknown_key_suggests_the_right_one(data):
    """A misspelt key is an error naming the full key with a did-you-mean suggestion."""
    data["muscles"]["SO"]["f_maxN"] = 500.0
    msg = _error(data)
    assert "muscles.SO.f_maxN" in msg
    assert "did you mean 'f_max_N'" in msg


def test_unknown_top_level_table(data):
    """An unknown table is rejected too (with the nearest table name)."""
    data["ground_"] = {}
    msg = _error(data)
    assert "ground_" in msg and "did you mean 'ground'" in msg


def test_unknown_top_level_key_is_named_without_leading_dot(data):
    """The unknown top-level key is named as written in the file."""
    data["ground_"] = {}
    assert "unknown key 'ground_'" in _error(data)


def test_set_dotted_rejects_unknown_keys(data):
    """Overrides cannot create keys: a misspelt leaf gets a suggestion, a misspelt table is named."""
    with pytest.raises(ConfigError, match=r"muscles\.SO\.f_maxN.*did you mean 'f_max_N'"):
        config.set_dotted(data, "muscles.SO.f_maxN", 1.0)
    with pytest.raises(ConfigError, match="musclez"):
        config.set_dotted(data, "musclez.SO.f_max_N", 1.0)
    assert "f_maxN" not in data["muscles"]["SO"]


@pytest.mark.parametrize("key,value,fragment", [
    ("controller.kappa", -1, "controller.kappa = -1: allowed range is [0, 10000]"),
    ("sim.dt_s", 0, "sim.dt_s = 0: allowed range is (1e-05, 0.005] s"),
    ("body.mass_kg", 500.0, "body.mass_kg = 500.0: allowed range is [10, 200] kg"),
    ("cpg.duty_factor", 0.0, "cpg.duty_factor = 0.0: allowed range is (0, 1)"),
    ("muscles.GC.f_max_N", 0.0, "muscles.GC.f_max_N = 0.0: allowed range is (0, 100000] N"),
])
def test_out_of_range_names_field_and_range(data, key, value, fragment):
    """A value outside its range is an error naming the field, the value and the allowed range (not clamped)."""
    config.set_dotted(data, key, value)
    assert fragment in _error(data)


def test_boundary_values_accepted(data):
    """Closed bounds are inclusive: kappa = 0 (no feedback) is a valid config."""
    config.set_dotted(data, "controller.kappa", 0)
    assert config.config_from_dict(data).controller.kappa == 0.0


@pytest.mark.parametrize("override,fragment", [
    ("controller.kappa=-1", "controller.kappa"),
    ("sim.dt_s=0", "sim.dt_s"),
    ("sim.dt_s=inf", "must be a finite number"),
    ("body.mass_kg=nan", "must be a finite number"),
])
def test_parse_override_then_validate(data, override, fragment):
    """`KEY=VALUE` overrides are parsed as TOML values and validated like the file."""
    key, value = config.parse_override(override)
    config.set_dotted(data, key, value)
    assert fragment in _error(data)


def test_parse_override_values():
    """Override values are TOML (numbers, strings); a bare word falls back to a string."""
    assert config.parse_override("controller.kappa=100") == ("controller.kappa", 100)
    assert config.parse_override(" sim.dt_s = 1e-4") == ("sim.dt_s", 1e-4)
    assert config.parse_override("reference.hip_source=winter_hip") == ("reference.hip_source", "winter_hip")
    assert config.parse_override('reference.hip_source="thigh"') == ("reference.hip_source", "thigh")
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        config.parse_override("controller.kappa")


def test_load_config_with_overrides(default_config_path):
    """Overrides given to load_config change exactly those fields (int accepted for a float field)."""
    cfg = config.load_config(default_config_path, {"controller.kappa": 100, "reference.hip_source": "winter_hip"})
    assert cfg.controller.kappa == 100.0 and isinstance(cfg.controller.kappa, float)
    assert cfg.reference.hip_source == "winter_hip"
    with pytest.raises(ConfigError, match="did you mean 'kappa'"):
        config.load_config(default_config_path, {"controller.kapa": 100})


def test_missing_key_raises(data):
    """Every key is required: dropping one is an error naming it."""
    del data["ground"]["kz_N_m"]
    assert "missing key 'ground.kz_N_m'" in _error(data)


def test_missing_table_raises(data):
    del data["muscles"]["GC"]
    assert "missing key 'muscles.GC'" in _error(data)


@pytest.mark.parametrize("key,value,fragment", [
    ("body.mass_kg", "heavy", "must be a number"),
    ("cpg.duty_factor", True, "must be a number"),
    ("reference.n_harmonics", 2.5, "must be an integer"),
    ("sim.integrator", "rk4", "must be one of euler"),
    ("reference.hip_source", 1, "must be one of thigh, winter_hip"),
    ("muscles.SO", 5.0, "[muscles.SO] must be a table"),
])
def test_wrong_type_raises(data, key, value, fragment):
    """A value of the wrong type (string for a number, bool, non-integer, unknown choice) is an error."""
    *path, leaf = key.split(".")
    node = data
    for part in path:
        node = node[part]
    node[leaf] = value  # as written in a file (set_dotted itself refuses a value for a table)
    msg = _error(data)
    assert fragment in msg
    assert key in msg or key in fragment


def test_integral_float_accepted_for_int_field(data):
    """An integer-valued float (8.0) is fine for an int field and stored as int."""
    data["reference"]["n_harmonics"] = 8.0
    n = config.config_from_dict(data).reference.n_harmonics
    assert n == 8 and isinstance(n, int)


@pytest.mark.parametrize("value", [math.inf, math.nan], ids=["inf", "nan"])
def test_non_finite_int_field_is_config_error(data, value):
    """A non-finite value for an integer field is a ConfigError naming the field (as for float fields)."""
    data["walk"]["steady_cycles"] = value
    with pytest.raises(ConfigError, match="walk.steady_cycles"):
        config.config_from_dict(data)


def test_mass_fractions_must_sum_to_one(data):
    """hat + 2 (thigh + shank + foot) must be 1: the segment table is of the whole body."""
    data["body"]["hat_mass_fraction"] = 0.70
    msg = _error(data)
    assert "mass fractions sum to 1.0220" in msg
    # within the 1e-3 tolerance it is accepted
    data["body"]["hat_mass_fraction"] = 0.6785
    config.config_from_dict(data)


@pytest.mark.parametrize("changes,fragment", [
    ({"ground.contact_off_N": 30.0}, "ground.contact_off_N = 30.0: must be <= contact_on_N"),
    ({"ground.inset_m": 0.1}, "ground.inset_m = 0.1: must be below sole_length_m / 2"),
    ({"sim.record_interval_s": 2e-4, "sim.dt_s": 1e-3}, "sim.record_interval_s = 0.0002: must be >= sim.dt_s"),
])
def test_cross_field_checks(data, changes, fragment):
    """Consistency between fields: hysteresis order, sole geometry, sampling vs step."""
    for k, v in changes.items():
        config.set_dotted(data, k, v)
    assert fragment in _error(data)


def test_missing_file_and_bad_toml(tmp_path):
    """A missing file or invalid TOML is a ConfigError naming the file."""
    with pytest.raises(ConfigError, match="not found"):
        config.load_dict(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[body\nmass_kg = 1\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        config.load_dict(bad)
