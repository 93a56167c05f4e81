"""The ground force on each sole point of the trailing foot in the last 6 ms before lift-off.

Walks one walker (``--config``, ``--set``; no reset) for ``--seconds``, recording every step the sole
points' positions, velocities, anchors and the force the ground stage gives them, and prints for each
lift-off after ``--from-s`` the peak |horizontal force| of the foot in its last 6 ms, with the vertical
force at that instant and each point's share: spring (-k_x (x - x0)) and damper (-c_x v_x) parts,
height and horizontal velocity. Writes the rows as JSON (``--out``).

    python benchmarks/liftoff_shear.py --out liftoff.json [--set ground.mu_static=0.9 --set ground.mu_sliding=0.8]
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--from-s", type=float, default=4.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    from mjx_walker import engine
    from mjx_walker.config import walker_config as config_mod
    from mjx_walker.engine.chunk import Recorder
    from mjx_walker.model import contact, walker
    from mjx_walker.model.step import _position

    cfg = config_mod.load_config(a.config, dict(config_mod.parse_override(t) for t in a.set))
    w = walker.make_walker(cfg)
    p = engine.batch([walker.params_from_config(cfg, xp=np)])
    s = engine.init_batch(w, p)

    def rec(w, p, s):  # what the next step's ground stage computes from this state
        d = _position(w, s)
        pts = walker.sole_points_world(w, p, d)
        vel = jnp.sum(walker.sole_jacobians(w, d, pts) * s.qvel[:, None], -2)
        fx, fz, anchor, touching, _, _ = contact.ground_forces(
            pts[..., 0], pts[..., 2], vel[..., 0], vel[..., 2], s.anchor, s.touching, s.sliding, p.kx, p.cx, p.kz,
            p.cz, p.mu, p.mu_static, p.mu_sliding)
        return dict(x=pts[..., 0], z=pts[..., 2], vx=vel[..., 0], anchor=anchor, fx=fx, fz=fz, touching=touching,
                    in_contact=s.in_contact)

    steps = int(round(a.seconds / w.dt))
    res = engine.rollout(w, p, s, steps, chunk_steps=int(round(1.0 / w.dt)), recorder=Recorder(1, rec),
                         stop_when_done=False)
    r = {k: np.asarray(v)[0] for k, v in res.records.items()}
    bw = cfg.body.mass_kg * cfg.body.gravity_m_s2
    n6 = int(round(0.006 / w.dt))
    g = cfg.ground
    rows = []
    for f in range(2):
        ic = r["in_contact"][:, f]
        for t in np.flatnonzero(ic[:-1] & ~ic[1:]) + 1:
            if t * w.dt < a.from_s or t < n6:
                continue
            win = slice(t - n6, t + 1)
            tot_x, tot_z = r["fx"][win, f].sum(-1), r["fz"][win, f].sum(-1)
            k = int(np.argmax(np.abs(tot_x)))
            on = r["touching"][win, f][k]
            rows.append({"foot": "right" if f == 0 else "left", "liftoff_s": round(t * w.dt, 4),
                         "peak_abs_fx_BW": round(float(np.abs(tot_x).max() / bw), 4),
                         "fz_at_peak_BW": round(float(tot_z[k] / bw), 4), "ms_before_liftoff": (n6 - k) * w.dt * 1000,
                         "point_fx_BW": (r["fx"][win, f][k] / bw).round(3).tolist(),
                         "point_fz_BW": (r["fz"][win, f][k] / bw).round(3).tolist(),
                         "point_spring_BW": (-g.kx_N_m * (r["x"] - r["anchor"])[win, f][k] * on / bw).round(3).tolist(),
                         "point_damper_BW": (-g.cx_Ns_m * r["vx"][win, f][k] * on / bw).round(3).tolist(),
                         "point_z_mm": (r["z"][win, f][k] * 1000).round(2).tolist(),
                         "point_vx_m_s": r["vx"][win, f][k].round(3).tolist()})
    for row in rows:
        print(json.dumps(row))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"config": a.config, "set": a.set, "seconds": a.seconds, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
