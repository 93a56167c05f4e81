"""The feedforward pattern beside eq. (5) (``[feedforward]``, ``controller.feedforward`` / ``command``) and
the ``feedforward`` command that fits it from a walk."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_walker.cli import main
from mjx_walker.config import walker_config as config
from mjx_walker.config.walker_config import MUSCLES, ConfigError
from mjx_walker.engine.chunk import make_chunk
from mjx_walker.engine.loop import batch, init_batch
from mjx_walker.model import controller, walker

def _pattern(h, seed=0, scale=0.1):
    """``[feedforward]`` overrides: H harmonics, a mean of 0.2 and small random harmonics per muscle."""
    rng = np.random.default_rng(seed)
    out = {"feedforward.harmonics": h}
    for m in MUSCLES:
        c = scale * rng.standard_normal(2 * h + 1)
        c[0] = 0.2
        out[f"feedforward.{m}"] = [float(x) for x in c]
    return out


def test_pattern_is_the_fourier_series_of_the_phase():
    coef = np.zeros((5, 9))  # H = 2: a0, a1, a2, b1, b2
    coef[0] = 0.3
    coef[1, 0] = 0.5   # IL: + 0.5 cos phi
    coef[4, 1] = -0.2  # GM: - 0.2 sin 2 phi
    phi = jnp.array([0.0, 0.7, math.pi, 5.0])
    ff = np.asarray(controller.feedforward(jnp.asarray(coef), phi))
    np.testing.assert_allclose(ff[:, 0], 0.3 + 0.5 * np.cos(phi), atol=1e-12)
    np.testing.assert_allclose(ff[:, 1], 0.3 - 0.2 * np.sin(2 * phi), atol=1e-12)
    np.testing.assert_allclose(ff[:, 2:], 0.3, atol=1e-12)
    # per leg: (2,) phases give (2, 9)
    assert controller.feedforward(jnp.asarray(coef), phi[:2]).shape == (2, 9)


def test_command_blends_and_clips():
    fb = jnp.array([-3.0, 0.4, 0.9, 5.0])
    ff = jnp.array([0.5, 0.2, 1.4, 0.1])
    np.testing.assert_array_equal(controller.command(fb, ff, 1.0), jnp.clip(fb, 0, 1))  # eq. (5) alone
    np.testing.assert_array_equal(controller.command(fb, ff, 0.0), jnp.clip(ff, 0, 1))  # the pattern alone
    np.testing.assert_allclose(controller.command(fb, ff, 0.25), [0.0, 0.25, 1.0, 1.0], atol=1e-12)


def test_share_one_is_eq5_and_share_zero_the_pattern_on_the_walker():
    cfg = config.load_config(None, dict(_pattern(3), **{"feedforward.share": 1.0}))
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg)
    s = walker.init_state(w, p)
    th, thd = walker.leg_angles(w, s.qpos, s.qvel)
    L, Ld = walker.muscle_state(p, th, thd)
    plain = walker.params_from_config(config.load_config(None))
    np.testing.assert_array_equal(walker.excitation(p, L, Ld, s.phi), walker.excitation(plain, L, Ld, s.phi))
    u0 = walker.excitation(p.replace(ff_share=jnp.asarray(0.0, p.ff_share.dtype)), L, Ld, s.phi)
    np.testing.assert_allclose(u0, jnp.clip(controller.feedforward(p.ff_coef, s.phi), 0, 1), atol=1e-15)
    assert p.ff_coef.shape == (7, 9) and plain.ff_coef.shape == (1, 9)


def test_no_feedforward_is_the_papers_step_bit_for_bit():
    """Without [feedforward] (harmonics 0) the excitation is controller.activation's, on a walked state."""
    cfg = config.load_config(None)
    assert cfg.feedforward == config.FeedforwardConfig() and cfg.feedforward.share == 1.0
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg)
    assert np.all(np.asarray(p.ff_coef) == 0)
    # eq. (5) as written in controller.activation, on the state after 30 steps of the walker's own chunk
    s = jax.jit(make_chunk(w, 30))(batch([p]), init_batch(w, batch([p])), None)[0]
    one = jax.tree_util.tree_map(lambda x: x[0], s)
    th, thd = walker.leg_angles(w, one.qpos, one.qvel)
    L, Ld = walker.muscle_state(p, th, thd)
    th_star, _ = walker.reference_angles(p, one.phi)
    L_star = controller.desired_length(th_star, p.l_bar, p.arms, p.theta_bar)
    np.testing.assert_array_equal(walker.excitation(p, L, Ld, one.phi),
                                  controller.activation(L, Ld, L_star, p.l_bar, p.kappa, p.sigma, p.v_max))


@pytest.mark.parametrize("over, match", [
    ({"feedforward.harmonics": 2, "feedforward.IL": [0.1, 0.0, 0.0]}, r"feedforward\.IL: must list 2 feedforward"),
    ({"feedforward.IL": [0.1]}, r"feedforward\.IL: lists 1 coefficients but feedforward\.harmonics = 0"),
    ({"feedforward.share": 0.5}, r"feedforward\.share = 0\.5: without a pattern"),
    ({"feedforward.share": 1.5}, r"feedforward\.share"),
    ({"feedforward.harmonics": 31}, r"feedforward\.harmonics"),
])
def test_bad_feedforward_tables_name_the_field(over, match):
    with pytest.raises(ConfigError, match=match):
        config.load_config(None, over)


def test_harmonics_is_a_compiled_size_and_share_is_per_case_data():
    from mjx_walker.model import body

    assert body.is_model_key("feedforward.harmonics") and not body.is_model_key("feedforward.share")
    a = config.load_config(None, _pattern(2))
    b = config.load_config(None, dict(_pattern(2, seed=1), **{"feedforward.share": 0.3}))
    assert body.model_key(a) == body.model_key(b) != body.model_key(config.load_config(None, _pattern(3)))


def test_feedforward_command_fits_a_walk_and_refuses_a_delayed_one(tmp_path):
    run = tmp_path / "walk"
    assert main(["walk", "--seconds", "1.5", "--out", str(run), "--no-figures", "--quiet"]) == 0
    out = tmp_path / "ff.toml"
    assert main(["feedforward", str(run), "--harmonics", "6", "--share", "0.4", "--window", "1.0",
                 "--out", str(out)]) == 0
    cfg = config.load_config(out)
    assert cfg.feedforward.harmonics == 6 and cfg.feedforward.share == 0.4
    assert all(len(getattr(cfg.feedforward, m)) == 13 for m in MUSCLES)
    # everything else is the walked config
    base = config.load_config(run / "config.toml")
    assert cfg.controller == base.controller and cfg.muscles == base.muscles
    # the pattern reproduces the run's own excitation at its samples (what the command reports)
    from mjx_walker.experiments import feedforward as ff

    _, phi, u = ff.excitation_of_run(run, 1.0)
    fit = np.clip(np.asarray(controller.feedforward(jnp.asarray(walker.feedforward_coef(cfg.feedforward)),
                                                    jnp.asarray(phi))), 0, 1)
    assert np.sqrt(((fit - u) ** 2).mean()) < 0.1
    assert u.std() > 0.01  # a pattern that varies, not a constant
    # a run with a proprioceptive or loop delay, the trunk term, or a feedforward of its own: refused before any fit
    import shutil

    for key, value in (("delays.proprioceptive_ms", 1.0), ("delays.ankle_loop_ms", 1.0), ("trunk", 1.0),
                       ("feedforward", None)):
        other = tmp_path / f"other-{key}"
        shutil.copytree(run, other)
        raw = config.load_dict(run / "config.toml") if value is not None else config.load_dict(out)
        if key == "trunk":  # a run with the trunk-pitch term: its excitation is not eq. (5)'s
            raw["trunk"] = {"feedback": True, "kp": value}
        elif value is not None:
            raw["delays"] = dict(raw.get("delays", {}), buffer_ms=2.0, **{key.split(".")[1]: value})
        (other / "config.toml").write_text(config.dumps_toml(raw))
        what = "already had a feedforward" if key == "feedforward" else key.split(".")[-1]
        with pytest.raises(ConfigError, match=what):  # the refusal names what it refused
            ff.fit(other, 6, 0.5, 0.2)
        assert main(["feedforward", str(other), "--window", "0.2", "--out", str(tmp_path / "x.toml")]) == 2
        assert not (tmp_path / "x.toml").exists()
    assert main(["feedforward", str(run), "--window", "99", "--out", str(tmp_path / "y.toml")]) == 2
    # a window shorter than the cycle leaves phases unsampled: refused, naming --window and --harmonics
    with pytest.raises(ConfigError, match=r"--window 0.1 s with --harmonics 6: the window's phases fill"):
        ff.fit(run, 6, 0.5, 0.1)
    # --out must not be the run's own config, nor a directory
    assert main(["feedforward", str(run), "--window", "1.0", "--out", str(run / "config.toml")]) == 2
    assert main(["feedforward", str(run), "--window", "1.0", "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "y.toml").exists()


def test_the_mujoco_c_baselines_refuse_a_feedforward(tmp_path, capsys):
    from mjx_walker.experiments import baseline

    p = walker.params_from_config(config.load_config(None, _pattern(1)), xp=np)
    with pytest.raises(ValueError, match="feedforward"):
        baseline.refuse_unsupported(p)
    baseline.refuse_unsupported(walker.params_from_config(config.load_config(None), xp=np))  # eq. 5 alone: fine
    out = tmp_path / "bench.json"
    assert main(["bench", "--batches", "1", "--seconds", "0.01", "--mujoco-c", "1", "--out", str(out),
                 "--set", "feedforward.harmonics=1", *[f"--set=feedforward.{m}=[0.1, 0.0, 0.0]" for m in MUSCLES]]) == 2
    assert "feedforward pattern, delays, activation dynamics or the trunk term" in capsys.readouterr().err and not out.exists()
