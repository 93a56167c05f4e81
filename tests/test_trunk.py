"""The trunk-pitch term on the stance hip (beyond the paper, ``[trunk]``): its signs, its gating by
foot contact, that its gains are per-case data, that at zero gain it is the walker without it, and the
config's refusals. (The fused kernel with the term and per-loop delays: tests/test_kernel.py.)"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_walker import engine
from mjx_walker.config import walker_config as config
from mjx_walker.model import controller, walker

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "default.toml"
EXT, FLEX = ("GM", "BFL"), ("IL", "RF")


def _col(m):
    return config.MUSCLES.index(m)


def test_a_forward_lean_excites_the_stance_hip_extensors_and_relaxes_its_flexors():
    gains = jnp.asarray([2.0, 0.3, 0.05])
    stance = jnp.asarray([True, False])
    u = np.asarray(controller.trunk(jnp.asarray(-0.10), jnp.asarray(-0.4), stance, gains))  # leaning, rotating forward
    e = 2.0 * (0.05 + 0.10) + 0.3 * 0.4
    for m in EXT:
        assert u[0, _col(m)] == pytest.approx(e, rel=1e-6)
    for m in FLEX:
        assert u[0, _col(m)] == pytest.approx(-e, rel=1e-6)
    others = [_col(m) for m in config.MUSCLES if m not in EXT + FLEX]
    assert np.all(u[0, others] == 0) and np.all(u[1] == 0)  # knee and ankle muscles untouched; the swing leg too
    # a backward lean reverses it; at the reference and at rest the term is zero
    back = np.asarray(controller.trunk(jnp.asarray(0.25), jnp.asarray(0.0), stance, gains))
    assert back[0, _col("GM")] < 0 < back[0, _col("IL")]
    np.testing.assert_array_equal(np.asarray(controller.trunk(jnp.asarray(0.05), jnp.asarray(0.0), stance, gains)), 0)


def test_positive_pitch_leans_the_hat_backward():
    """The sign convention the term's docstring states: + pitch moves the HAT top behind the hip."""
    cfg = config.load_config(DEFAULT)
    w, p = walker.make_walker(cfg), walker.params_from_config(cfg)
    q = jnp.asarray(w.template.qpos).at[w.index.root_qpos[2]].set(0.2)
    pts = walker.stick_points(w, p, q)
    assert float(pts[0, 0] - pts[1, 0]) < -0.05


def _roll(cfg, plist, steps):
    w = walker.make_walker(cfg)
    b = engine.batch(plist)
    return engine.rollout(w, b, engine.init_batch(w, b), steps, chunk_steps=steps, stop_when_done=False).state


def test_zero_gain_is_the_walker_without_it_and_the_gains_are_per_case_data():
    off = config.load_config(DEFAULT, {"delays.buffer_ms": 5.0, "delays.hip_loop_ms": 5.0})
    on = config.load_config(DEFAULT, {"delays.buffer_ms": 5.0, "delays.hip_loop_ms": 5.0, "trunk.feedback": True})
    p_on = walker.params_from_config(on, xp=np)
    assert p_on.trunk.shape == (3,) and walker.params_from_config(off, xp=np).trunk.shape == (0,)
    steps = 400  # 0.2 s at 0.5 ms: both feet reach the ground, so the stance gate opens
    ref = _roll(off, [walker.params_from_config(off, xp=np)], steps)
    got = _roll(on, [p_on, p_on.replace(trunk=np.asarray([3.0, 0.3, 0.0])),
                     p_on.replace(trunk=np.asarray([3.0, 0.3, 0.1]))], steps)
    np.testing.assert_allclose(np.asarray(got.qpos[0]), np.asarray(ref.qpos[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(got.act[0]), np.asarray(ref.act[0]), rtol=0, atol=1e-12)
    assert np.asarray(got.n_touchdown)[0].sum() >= 1
    q = np.asarray(got.qpos)
    assert np.abs(q[1] - q[0]).max() > 1e-6 and np.abs(q[2] - q[1]).max() > 1e-6  # gains and reference act


def test_trunk_feedback_is_a_compiled_switch_and_refused_where_unsupported(tmp_path):
    from mjx_walker.experiments import baseline
    from mjx_walker.model import body

    assert body.is_model_key("trunk.feedback") and not body.is_model_key("trunk.kp")
    with pytest.raises(config.ConfigError, match=r"trunk.kd"):
        config.load_config(DEFAULT, {"trunk.kd": -1.0, "trunk.feedback": True})
    # gains without the compiled term would do nothing: refused, not ignored
    with pytest.raises(config.ConfigError, match=r"with trunk.feedback = false"):
        config.load_config(DEFAULT, {"trunk.kp": 1.0})
    p = walker.params_from_config(config.load_config(DEFAULT, {"trunk.feedback": True, "trunk.kp": 1.0}), xp=np)
    with pytest.raises(ValueError, match="trunk"):
        baseline.refuse_unsupported(p)


def test_a_batch_that_mixes_the_switch_is_refused_naming_it():
    """The compiled-model check names what differs: the trunk switch, not the sections that agree."""
    from mjx_walker.model import body

    off = config.load_config(DEFAULT)
    on = config.load_config(DEFAULT, {"trunk.feedback": True})
    heavy = config.load_config(DEFAULT, {"trunk.feedback": True, "body.mass_kg": 70.0})
    assert body.model_differences(on, body.model_key(off)) == ["trunk.feedback"]
    assert body.model_differences(heavy, body.model_key(off)) == ["[body]", "trunk.feedback"]
    assert body.model_differences(off, body.model_key(off)) == []
