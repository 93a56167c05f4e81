"""How long the steady states must walk (issue 8): a sweep's steady states from shorter walks against
those of its own ``[steady]`` walk, per reset mode.

For each ``(settle_s, after_switch_s)`` pair the sweep's steady states are run again (one batched rollout
each, the sweep's walker, modes, dt and lag) and compared with the reference (``--ref``, default the
sweep file's own ``[steady]``): the cycle (ms and %), and the distance of each acceptance reference state (the orbit
``acceptance.after_contact_s`` after the last right heel contact) from the reference's orbit, in units
of the ``[acceptance]`` tolerances (``outcome.orbit_distance``: 1 is the early-acceptance limit; a
steady state much nearer than 1 is the same gait for what the sweep checks). Prints one table and
writes a JSON list of rows.

    python benchmarks/steady_convergence.py --sweep fig5 --ref 10:10 --walks 10:20 3:7 4:6 --out FILE.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default="fig5")
    ap.add_argument("--walks", nargs="+", default=["5:5", "4:6", "6:4"],
                    help="settle_s:after_switch_s pairs to compare with the sweep's own")
    ap.add_argument("--ref", default=None, help="settle_s:after_switch_s of the reference (default: the sweep's own)")
    ap.add_argument("--float32", action="store_true", help="(default float64)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", not a.float32)
    from mjx_walker.engine import steady
    from mjx_walker.experiments import sweep
    from mjx_walker.model import walker
    from mjx_walker.model.outcome import orbit_distance

    sw = sweep.load(a.sweep)
    w = walker.make_walker(sw.variants[0])
    lag = sweep.orbit_lag_steps(sw)
    acc = sw.spec.acceptance
    scale = np.array([acc.position, acc.velocity, acc.phase])
    ref_spec = sw.spec.steady
    if a.ref:
        r_settle, r_after = (float(x) for x in a.ref.split(":"))
        ref_spec = dataclasses.replace(ref_spec, settle_s=r_settle, after_switch_s=r_after)

    def run(spec):
        t0 = time.perf_counter()
        st = steady.run(w, sw.variants, sw.spec.modes, spec, orbit_lag=lag)
        return st, time.perf_counter() - t0

    ref, ref_wall = run(ref_spec)
    labels = [f"{sw.config_names()[sw.variant_index[i // len(sw.spec.modes)][0]]}/{sw.spec.modes[i % len(sw.spec.modes)]}"
              for i in range(len(ref.cycle_s))]
    refs = [np.stack([np.asarray(getattr(o, f)) for o in ref.orbit_state], axis=1) for f in ("qpos", "qvel", "phi")]
    rows = []
    print(f"reference: settle {ref_spec.settle_s:g} s + {ref_spec.after_switch_s:g} s ({ref_wall:.1f} s wall); "
          f"distance in units of the acceptance tolerances {scale.tolist()}")
    print(f"{'walk':>9s} {'case':>14s} {'conv':>5s} {'cycle ms':>9s} {'dcycle %':>9s} {'change %':>9s} {'distance':>9s}")
    for pair in a.walks:
        settle_s, after_s = (float(x) for x in pair.split(":"))
        spec = dataclasses.replace(ref_spec, settle_s=settle_s, after_switch_s=after_s)
        st, wall = run(spec)
        for i, lab in enumerate(labels):
            o = st.orbit_state[1]  # the state at the lag itself
            d = float(orbit_distance(np.asarray(o.qpos)[i], np.asarray(o.qvel)[i], np.asarray(o.phi)[i],
                                     refs[0][i], refs[1][i], refs[2][i], scale))
            row = dict(sweep=a.sweep, settle_s=settle_s, after_switch_s=after_s, case=lab,
                       converged=bool(st.converged[i]), cycle_s=float(st.cycle_s[i]),
                       ref_cycle_s=float(ref.cycle_s[i]),
                       dcycle_pct=float(100 * (st.cycle_s[i] - ref.cycle_s[i]) / ref.cycle_s[i]),
                       change_pct=float(st.change_pct[i]), distance=d, wall_s=wall,
                       dtype=str(np.asarray(o.qpos).dtype), device=str(jax.devices()[0]))
            rows.append(row)
            print(f"{settle_s:4g}+{after_s:<4g} {lab:>14s} {str(row['converged']):>5s} {1000 * row['cycle_s']:9.2f} "
                  f"{row['dcycle_pct']:+9.3f} {row['change_pct']:9.3f} {d:9.4f}", flush=True)
        if a.out:
            with open(a.out, "w") as fh:
                json.dump(dict(reference=dataclasses.asdict(ref_spec), rows=rows), fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
