"""How far the unpushed walker's own state strays from its steady reference at the early-acceptance
check (the tolerances of ``[acceptance]`` must be above this): per mode, over 12 s of walking from the
steady state, compared ``LAG`` s after every right heel contact (0: just after it, the default check):
the largest |q - q_ref| (all of qpos but x), |qdot - qdot_ref| and phase difference against the
reference state itself, and ``distance``, what the check uses (``outcome.orbit_distance`` with the
default tolerances: <= 1 is on the orbit; for LAG > 0 against the orbit from one step before to one
after).

    python benchmarks/orbit_noise.py --dt 0.001 --damping implicit --lag 0 [--float64] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=0.0005)
    ap.add_argument("--damping", default="explicit", choices=("explicit", "implicit"))
    ap.add_argument("--lag", type=float, default=0.0, help="s after the right heel contact")
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", a.float64)
    from mjx_walker.config import walker_config as config
    from mjx_walker import engine
    from mjx_walker.engine import steady
    from mjx_walker.model import walker
    from mjx_walker.model.outcome import orbit_distance

    lag = int(round(a.lag / a.dt))
    cfg = config.load_config(None, {"sim.dt_s": a.dt, "sim.contact_damping": a.damping})
    w = walker.make_walker(cfg)
    modes = ("none", "contact", "off", "both")
    st = steady.run(w, [cfg], modes, steady.SteadySpec(settle_s=10.0, after_switch_s=10.0, strides=5,
                                                       tolerance_pct=0.5), orbit_lag=lag)
    s = steady.take(st, np.arange(4))
    p = engine.batch([walker.params_from_config(cfg, reset=m, xp=np) for m in modes])
    steps = int(round(12.0 / a.dt))
    p = p.replace(stop_step=np.asarray(s.step) + steps)
    rec = engine.Recorder(1, lambda w_, q, x: dict(qpos=x.qpos, qvel=x.qvel, phi=x.phi, hc=x.last_hc[0], step=x.step))
    r = engine.rollout(w, p, s, steps, recorder=rec).records
    o = st.orbit_state
    scale = np.array([0.01, 0.1, 0.01])  # the [acceptance] defaults: position, velocity, phase
    rows = []
    for i, m in enumerate(modes):
        ks = np.nonzero(r["step"][i] - 1 - r["hc"][i] == lag)[0]
        c = o[1]  # the reference state itself
        dq = [float(np.abs(r["qpos"][i, k, 1:] - np.asarray(c.qpos)[i, 1:]).max()) for k in ks]
        dv = [float(np.abs(r["qvel"][i, k] - np.asarray(c.qvel)[i]).max()) for k in ks]
        dp = [float(np.abs((r["phi"][i, k] - np.asarray(c.phi)[i] + np.pi) % (2 * np.pi) - np.pi).max()) for k in ks]
        refs = [np.stack([np.asarray(getattr(o_, f))[i] for o_ in o]) for f in ("qpos", "qvel", "phi")]
        dist = [float(orbit_distance(r["qpos"][i, k], r["qvel"][i, k], r["phi"][i, k], *refs, scale)) for k in ks]
        rows.append({"mode": m, "checks": len(ks), "max_dq": max(dq), "max_dv": max(dv), "max_dphi": max(dp),
                     "max_distance": max(dist), "dv_per_check": [round(x, 4) for x in dv],
                     "distance_per_check": [round(x, 3) for x in dist]})
        print(f"{m:8s} checks {len(ks):2d}  max |dq| {max(dq):.4f}  |dv| {max(dv):.3f}  |dphi| {max(dp):.4f}"
              f"  distance {max(dist):.2f}")
    doc = {"dt_s": a.dt, "contact_damping": a.damping, "lag_s": a.lag, "dtype": str(np.asarray(o[1].qpos).dtype),
           "device": str(jax.devices()[0]), "rows": rows}
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(doc, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
