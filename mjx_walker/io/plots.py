"""Figures of a finished run (paper Figs. 3 and 4). Plots read result arrays only; they never simulate.

Inputs are the trajectory dict (``dict(np.load("trajectory.npz"))``: times in s, angles in rad,
positions in m, GRF in N, activations in [0, 1]) and the metrics dict (``reset``,
``steady_window_s`` = [t0, t1] s or None, ...). Measured curves come from :mod:`mjx_walker.reference`.

Gait cycles run from right heel contact to the next right heel contact and are shown as 0-100 %.
:func:`cycles` and :func:`normalise` are public so analysis code can reuse the same normalisation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from mjx_walker.model import reference  # noqa: E402
from mjx_walker.config.walker_config import MUSCLES  # noqa: E402
from mjx_walker.analysis.limits import boundaries  # noqa: E402
from mjx_walker.io import results  # noqa: E402

N_PCT = 101
PCT = np.linspace(0.0, 100.0, N_PCT)
STICK_DT_S = 0.1
STICK_SPAN_S = 2.0
PERRY_CODES = {"IL": ("IL",), "GM": ("GMAX upper", "GMAX lower"), "VA": ("VASlat",), "BFS": ("BFSH",),
               "TA": ("TA",), "SO": ("SOL",), "RF": ("RF",), "BFL": ("BFLH",), "GC": ("GAS",)}
"""Our muscles -> Perry (1992) muscle codes (on/off timing; several codes: union of bursts)."""
ENVELOPE_COLS = {"SO": "soleus", "GC": "gastrocnemius", "TA": "tibialis_anterior", "BFL": "biceps_femoris",
                 "VA": "vastus_lateralis", "RF": "rectus_femoris", "GM": "gluteus_maximus"}
"""Our muscles -> Rajagopal et al. (2016) envelope columns (IL and BFS have none)."""
SIM_C, MEAS_C, BAND_C = "C3", "k", "0.8"


def _window(traj: dict, window: Sequence[float] | None) -> tuple[float, float]:
    """(t0, t1) in s: ``window`` clipped to the trajectory, or the whole trajectory if None."""
    t = np.asarray(traj["t"])
    if window is None:
        return float(t[0]), float(t[-1])
    return max(float(window[0]), float(t[0])), min(float(window[1]), float(t[-1]))


def _phase_cycles(traj: dict, t0: float, t1: float) -> list[tuple[float, float]]:
    """Last complete wrap of the right phase phi[:, 0] inside [t0, t1] (wrap: a drop of more than pi)."""
    t, phi = np.asarray(traj["t"]), np.asarray(traj["phi"])[:, 0]
    wraps = t[1:][np.diff(phi) < -np.pi]
    wraps = wraps[(wraps >= t0) & (wraps <= t1)]
    return [(float(wraps[-2]), float(wraps[-1]))] if wraps.size >= 2 else []


def _cycles_with_source(traj: dict, window) -> tuple[list[tuple[float, float]], str]:
    t0, t1 = _window(traj, window)
    hc = np.sort(np.asarray(traj.get("right_hc_t", []), dtype=float).ravel())
    hc = hc[(hc >= t0) & (hc <= t1)]
    if hc.size >= 2:
        return [(float(a), float(b)) for a, b in zip(hc[:-1], hc[1:])], "heel contact"
    if "phi" in traj:
        ph = _phase_cycles(traj, t0, t1)
        if ph:
            return ph, "phase"
    return [], "none"


def cycles(traj: dict, window: Sequence[float] | None = None) -> list[tuple[float, float]]:
    """Gait cycles (t_a, t_b) in s inside ``window`` ([t0, t1] s; None: whole trajectory).

    Consecutive right heel contacts ``traj["right_hc_t"]``; with fewer than two in the window, the
    last complete wrap of the right-leg phase ``traj["phi"][:, 0]``; otherwise an empty list.
    """
    return _cycles_with_source(traj, window)[0]


def normalise(traj: dict, key_fn: Callable[[dict], np.ndarray],
              cycles: Sequence[tuple[float, float]]) -> np.ndarray:
    """Resample ``key_fn(traj)`` (shape (N, ...), sampled at ``traj["t"]``) onto 101 points per cycle.

    Returns (n_cycles, 101, ...): point k of cycle (t_a, t_b) is at t_a + (t_b - t_a) * k / 100,
    linear interpolation, same units as the signal.
    """
    t = np.asarray(traj["t"], dtype=float)
    y = np.asarray(key_fn(traj), dtype=float)
    flat = y.reshape(y.shape[0], -1)
    out = np.empty((len(cycles), N_PCT, flat.shape[1]))
    for i, (ta, tb) in enumerate(cycles):
        tq = ta + (tb - ta) * np.linspace(0.0, 1.0, N_PCT)
        out[i] = np.stack([np.interp(tq, t, col) for col in flat.T], axis=1)
    return out.reshape((len(cycles), N_PCT) + y.shape[1:])


def toe_off_pct(traj: dict, cyc: Sequence[tuple[float, float]]) -> np.ndarray:
    """Right toe-off per cycle in % gait cycle (NaN where none): first ``right_to_t`` in (t_a, t_b),
    else the first True -> False change of ``in_contact[:, 0]`` there."""
    to = np.sort(np.asarray(traj.get("right_to_t", []), dtype=float).ravel())
    t = np.asarray(traj["t"], dtype=float)
    if to.size == 0 and "in_contact" in traj:
        c = np.asarray(traj["in_contact"])[:, 0].astype(bool)
        to = t[1:][c[:-1] & ~c[1:]]
    pct = []
    for ta, tb in cyc:
        inside = to[(to > ta) & (to < tb)]
        pct.append(100.0 * (inside[0] - ta) / (tb - ta) if inside.size else np.nan)
    return np.array(pct)


def fig3_stick(traj: dict, metrics: dict, path) -> None:
    """Stick diagram (paper Fig. 3): the walker every 0.1 s over the last <= 2 s of the steady window.

    Draws HAT (hip -> hat_top) and each leg hip -> knee -> ankle -> heel -> toe -> ankle; right leg
    dark, left leg light; ground at z = 0. Axes in m, equal aspect. Writes the figure to ``path``.
    """
    t = np.asarray(traj["t"], dtype=float)
    win = metrics.get("steady_window_s")
    t0, t1 = _window(traj, win) if win is not None else (max(t[0], t[-1] - STICK_SPAN_S), float(t[-1]))
    if t1 <= t0:  # window outside the trajectory: use its end
        t0, t1 = float(t[-1]) - STICK_SPAN_S, float(t[-1])
    t0 = max(t0, t1 - STICK_SPAN_S, float(t[0]))
    idx = np.unique(np.searchsorted(t, np.arange(t0, t1 + 1e-9, STICK_DT_S)).clip(0, t.size - 1))
    hip, hat = np.asarray(traj["hip"]), np.asarray(traj["hat_top"])
    pts = [np.asarray(traj[k]) for k in ("knee", "ankle", "heel", "toe")]
    styles = {0: dict(color="k", lw=1.3, label="right leg"), 1: dict(color="0.6", lw=1.0, label="left leg")}
    xspan = float(np.nan_to_num(np.nanmax(hip[idx, 0]) - np.nanmin(hip[idx, 0]))) + 1.0
    fig, ax = plt.subplots(figsize=(float(np.clip(2.8 + 2.1 * xspan, 6.0, 18.0)), 4.5))
    for i in idx:
        ax.plot([hip[i, 0], hat[i, 0]], [hip[i, 1], hat[i, 1]], color="C0", lw=1.5)
        for leg in (1, 0):  # left first so the right leg is drawn on top
            chain = np.stack([hip[i], pts[0][i, leg], pts[1][i, leg], pts[2][i, leg], pts[3][i, leg],
                              pts[1][i, leg]])
            ax.plot(chain[:, 0], chain[:, 1], color=styles[leg]["color"], lw=styles[leg]["lw"])
    xs = np.concatenate([hip[idx, 0], hat[idx, 0], pts[3][idx, :, 0].ravel(), pts[2][idx, :, 0].ravel()])
    ax.axhline(0.0, color="saddlebrown", lw=1.5)
    if np.isfinite(xs).any():
        ax.set_xlim(np.nanmin(xs) - 0.1, np.nanmax(xs) + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    handles = [Line2D([], [], color="C0", lw=1.5, label="HAT")] + \
              [Line2D([], [], color=s["color"], lw=s["lw"], label=s["label"]) for s in styles.values()] + \
              [Line2D([], [], color="saddlebrown", lw=1.5, label="ground")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    reset = metrics.get("reset", str(traj.get("reset", "?")))
    fell = " (fell)" if metrics.get("fell") else ""
    ax.set_title(f"Stick diagram, reset = {reset}{fell}: t = {t0:.2f}-{t1:.2f} s, every {STICK_DT_S:.1f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _events(ax, to_sim: float, first: bool) -> None:
    """Vertical lines: simulated HC (0 %) and TO (solid), Winter's TO (dotted); labels on top."""
    to_w = 100.0 * reference.winter_duty_factor()
    ax.axvline(0.0, color=SIM_C, lw=0.8)
    ax.axvline(to_w, color=MEAS_C, lw=0.9, ls=":", label="TO Winter" if first else None)
    tr = ax.get_xaxis_transform()
    ax.text(1.0, 0.97, "HC", transform=tr, fontsize=7, color=SIM_C, va="top")
    if np.isfinite(to_sim):
        ax.axvline(to_sim, color=SIM_C, lw=0.8, ls="--", label="TO sim" if first else None)
        ax.text(to_sim + 1.0, 0.97, "TO", transform=tr, fontsize=7, color=SIM_C, va="top")


def _sim(ax, data: np.ndarray | None, first: bool, thin: bool = True) -> None:
    """Per-cycle thin lines and the mean over cycles; ``data`` is (n_cycles, 101) or None."""
    if data is None or data.shape[0] == 0:
        ax.text(0.5, 0.5, "no complete simulated cycle", transform=ax.transAxes, ha="center",
                fontsize=8, color=SIM_C)
        return
    if thin and data.shape[0] > 1:
        ax.plot(PCT, data.T, color=SIM_C, lw=0.4, alpha=0.35)
    ax.plot(PCT, data.mean(0), color=SIM_C, lw=1.8, label="simulated" if first else None)


def _band(ax, pct, mean, sd, first: bool, label: str = "normative mean $\\pm$ SD") -> None:
    ax.fill_between(pct, mean - sd, mean + sd, color=BAND_C, alpha=0.6, lw=0, label=label if first else None)


def _letter(fig, ax, s: str) -> None:
    bb = ax.get_position()
    fig.text(bb.x0 - 0.035, bb.y1 + 0.012, s, fontsize=16, fontweight="bold")


def _fig4_angles(fig, grid, ang, to_sim: float) -> list:
    """Fig. 4 A: right hip / knee / ankle angles (deg) against Winter's stride and the normative band."""
    phase, w_ang = reference.winter_stride("thigh")
    norm = reference.normative()
    npct = norm["pct_gait_cycle"]
    sign = {"hip": 1.0, "knee": -1.0, "ankle": 1.0}
    titles = {"hip": "flexion +", "knee": "flexion \u2212", "ankle": "dorsiflexion +"}
    cols = {"hip": "hip_flexion_deg", "knee": "knee_flexion_deg", "ankle": "ankle_dorsiflexion_deg"}
    axes_a = []
    for j, joint in enumerate(("hip", "knee", "ankle")):
        axes_a.append(_against_winter(
            fig.add_subplot(grid[0, j]), j == 0, (npct, sign[joint] * norm[cols[joint] + "_mean"], norm[cols[joint] + "_sd"]),
            (100 * phase / (2 * np.pi), np.rad2deg(w_ang[:, j])), None if ang is None else ang[..., j], to_sim,
            f"right {joint} angle ({titles[joint]})", "deg"))
    return axes_a


def _against_winter(ax, first: bool, band, measured, sim, to_sim: float, title: str, ylabel: str):
    """One Fig. 4 panel: the normative band (pct, mean, sd), Winter's trial (x, y), the simulated
    cycles and the contact events."""
    _band(ax, *band, first)
    ax.plot(*measured, color=MEAS_C, lw=1.3, label="Winter App. A" if first else None)
    _sim(ax, sim, first)
    _events(ax, to_sim, first)
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(ylabel)
    return ax


def _fig4_grf(fig, grid, grf, to_sim: float) -> list:
    """Fig. 4 B: the right foot's vertical and horizontal GRF (body weights) against Winter's."""
    norm = reference.normative()
    npct = norm["pct_gait_cycle"]
    wc = reference.winter_cycle()
    axes_b = []
    for j, (name, comp, wcol, ncol) in enumerate((("vertical", 1, "grf_vertical_BW", "grf_y_BW"),
                                                   ("horizontal (+forward)", 0, "grf_horizontal_BW", "grf_x_BW"))):
        axes_b.append(_against_winter(
            fig.add_subplot(grid[0, 3 + j]), j == 0, (npct, norm[ncol + "_mean"], norm[ncol + "_sd"]),
            (wc["pct_gait_cycle"], wc[wcol]), None if grf is None else grf[..., comp], to_sim, f"right GRF, {name}",
            "body weights"))
    return axes_b


def _fig4_activations(fig, grid, act, to_sim: float) -> list:
    """Fig. 4 C: right muscle activations against Perry's EMG timing and Rajagopal's envelopes."""
    onoff = reference.emg_onoff()
    env = reference.emg_envelopes()
    prim = onoff["timing_set"] == "primary"
    axes_c = []
    for m, mus in enumerate(MUSCLES):
        ax = fig.add_subplot(grid[m // 3, m % 3])
        axes_c.append(ax)
        first = m == 0
        sel = prim & np.isin(onoff["muscle_code"], PERRY_CODES[mus])
        for k, (on, off) in enumerate(zip(onoff["on_pct_gait_cycle"][sel], onoff["off_pct_gait_cycle"][sel])):
            ax.axvspan(on, off, color="0.87", lw=0, zorder=0,  # opaque: overlapping bursts form a union
                       label="EMG on (Perry 1992)" if first and k == 0 else None)
        if mus in ENVELOPE_COLS:
            e = env[ENVELOPE_COLS[mus]]
            ax.plot(env["pct_gait_cycle"], e / np.nanmax(e), color="0.35", lw=1.0, ls="--",
                    label="EMG envelope (Rajagopal 2016)")
        _sim(ax, None if act is None else act[..., m], first, thin=False)
        _events(ax, to_sim, first)
        ax.set_ylim(0.0, 1.05)
        ax.set_ylabel("activation")
        ax.text(0.99, 0.95, mus, transform=ax.transAxes, ha="right", va="top", fontsize=11, fontweight="bold",
                bbox=dict(facecolor="white", edgecolor="none", alpha=0.7, pad=1))
        if m // 3 == 2:
            ax.set_xlabel("% gait cycle")
    return axes_c


def fig4_comparison(traj: dict, metrics: dict, path) -> None:
    """Simulated vs measured gait over one cycle (paper Fig. 4); writes the figure to ``path``.

    A: right hip / knee / ankle angles (deg, model convention: anticlockwise of the distal link
    positive; knee flexion negative) vs Winter's stride and the normative band. B: right-foot GRF in
    body weights (vertical, horizontal +forward) vs Winter's trial and the normative band. C: right
    muscle activations [0, 1] vs Perry's EMG on/off timing (grey spans) and Rajagopal's envelopes.
    """
    cyc, source = _cycles_with_source(traj, metrics.get("steady_window_s"))
    n = len(cyc)
    bw = float(traj["body_weight_N"])
    ang = normalise(traj, lambda d: np.rad2deg(np.asarray(d["joint_angles"])[:, 0, :]), cyc) if n else None
    grf = normalise(traj, lambda d: np.asarray(d["grf"])[:, 0, :] / bw, cyc) if n else None
    act = normalise(traj, lambda d: np.asarray(d["act"])[:, 0, :], cyc) if n else None
    to_pct = toe_off_pct(traj, cyc) if n else np.array([np.nan])
    to_sim = float(np.nanmean(to_pct)) if np.isfinite(to_pct).any() else np.nan

    fig = plt.figure(figsize=(16, 12))
    outer = fig.add_gridspec(2, 1, height_ratios=[1.0, 1.55], hspace=0.28, left=0.05, right=0.985,
                             top=0.9, bottom=0.05)
    top = outer[0].subgridspec(1, 5, wspace=0.32)
    bot = outer[1].subgridspec(3, 3, hspace=0.45, wspace=0.16)

    axes_a = _fig4_angles(fig, top, ang, to_sim)
    axes_b = _fig4_grf(fig, top, grf, to_sim)
    axes_c = _fig4_activations(fig, bot, act, to_sim)
    handles, labels = [], []
    for ax in (axes_c[0], axes_c[1]):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, fontsize=9, ncol=len(labels), loc="lower center", frameon=False,
               bbox_to_anchor=(0.5, axes_c[0].get_position().y1 + 0.008))
    fig.legend(*axes_a[0].get_legend_handles_labels(), fontsize=9, ncol=5, loc="upper center", frameon=False,
               bbox_to_anchor=(0.5, 0.955))

    for ax in axes_a + axes_b + axes_c:
        ax.set_xlim(0.0, 100.0)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.25, lw=0.5)
    for ax in axes_a + axes_b:
        ax.set_xlabel("% gait cycle")
    _letter(fig, axes_a[0], "A")
    _letter(fig, axes_b[0], "B")
    _letter(fig, axes_c[0], "C")
    reset = metrics.get("reset", str(traj.get("reset", "?")))
    span = f"{cyc[0][0]:.2f}-{cyc[-1][1]:.2f} s" if n else "none"
    desc = {"heel contact": f"{n} cycle(s) between right heel contacts",
            "phase": "1 cycle from the right-leg phase (no heel-contact events)",
            "none": "no complete simulated cycle"}[source]
    to_txt = f", sim TO {to_sim:.1f} %" if np.isfinite(to_sim) else ""
    fig.suptitle(f"Simulated vs measured gait, reset = {reset}: {desc}, t = {span}{to_txt} "
                 f"(Winter TO {100 * reference.winter_duty_factor():.1f} %)", fontsize=13)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# Fig. 5: stability limits from a sweep's results
# ------------------------------------------------------------------------------------------------

MODE_TITLES = {"none": "without phase reset", "contact": "phase reset at foot contact",
               "off": "phase reset at foot-off", "both": "phase reset at contact and foot-off"}


def _series(ds) -> list[dict]:
    """The (config, axis values) combinations of a results Dataset, each a selection dict."""
    dims = [d for d in ds["outcome"].dims if d not in ("mode", "timing_pct", "magnitude_N")]
    out = []
    for idx in np.ndindex(*[ds.sizes[d] for d in dims]):
        out.append({d: ds[d].values[i] for d, i in zip(dims, idx)})
    return out


def _label(sel: dict, n_configs: int) -> str:
    parts = []
    for k, v in sel.items():
        if k == "config":
            if n_configs > 1:
                parts.append(str(v))
        else:
            parts.append(f"{k} = {float(v):g}")
    return ", ".join(parts)


def _fixed_margins(fig, nrow: int) -> None:
    """Margins in inches for the Fig. 5 grid of panels (shared axes: tick labels on the outer panels only,
    a two-line title above): what ``tight_layout`` finds for it, without its cost (measuring every tick
    label's extent took most of the plot's time; ``benchmarks/write_results.py``)."""
    w, h = fig.get_size_inches()
    panel_h = (h - 0.55 - 0.75) / nrow
    fig.subplots_adjust(left=0.75 / w, right=1 - 0.2 / w, bottom=0.55 / h, top=1 - 0.75 / h, wspace=0.1,
                        hspace=0.32 / panel_h)


def fig5(ds, path, rows: list[dict] | None = None) -> None:
    """Paper Fig. 5: per reset mode, the stable region between the backward (lower) and forward (upper)
    limits against push timing. No-reset limits drawn faintly in the other panels; non-contiguous
    survived sets (x) and limits at the edge of the grid (^, v) marked. Reads the results only
    (``rows``: ``results.boundaries(ds)`` when the caller has them already)."""

    rows = boundaries(ds) if rows is None else rows
    modes = [str(m) for m in ds["mode"].values]
    series = _series(ds)
    n_cfg = ds.sizes["config"]
    shown = series[:10]
    ncol = 2 if len(modes) > 1 else 1
    nrow = int(np.ceil(len(modes) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.6 * nrow), squeeze=False, sharex=True, sharey=True)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(shown))) if len(shown) > 1 else ["C0"]

    def pick(sel, mode):
        rr = [r for r in rows if r["mode"] == mode and all(r[k] == (v.item() if hasattr(v, "item") else v)
                                                             for k, v in sel.items())]
        rr.sort(key=lambda r: r["timing_pct"])
        return rr

    for k, mode in enumerate(modes):
        ax = axes[k // ncol][k % ncol]
        for si, sel in enumerate(shown):
            rr = pick(sel, mode)
            t = np.array([r["timing_pct"] for r in rr])
            lo = np.array([r["lower_N"] for r in rr], float)
            up = np.array([r["upper_N"] for r in rr], float)
            c = colors[si]
            if len(shown) == 1:
                ax.fill_between(t, lo, up, color=c, alpha=0.3, lw=0, label="keeps walking")
            ax.plot(t, up, "-", color=c, lw=1.4, label=_label(sel, n_cfg) or None)
            ax.plot(t, lo, "-", color=c, lw=1.4)
            nc = np.array([not (r["lower_contiguous"] and r["upper_contiguous"]) for r in rr])
            if nc.any():
                ax.plot(t[nc], np.zeros(nc.sum()), "x", color="C3", ms=5,
                        label="survived set not contiguous" if si == 0 else None)
            ub = np.array([not r["upper_bracketed"] for r in rr])
            lb = np.array([not r["lower_bracketed"] for r in rr])
            if ub.any():
                ax.plot(t[ub], up[ub], "^", color="C1", ms=4, label="limit at grid edge" if si == 0 else None)
            if lb.any():
                ax.plot(t[lb], lo[lb], "v", color="C1", ms=4)
            if mode != "none" and "none" in modes and len(shown) == 1:
                rn = pick(sel, "none")
                ax.plot([r["timing_pct"] for r in rn], [r["upper_N"] for r in rn], "--", color="0.5", lw=0.9,
                        label="without reset")
                ax.plot([r["timing_pct"] for r in rn], [r["lower_N"] for r in rn], "--", color="0.5", lw=0.9)
        ax.axhline(0, color="k", lw=0.5)
        # y given: the title's place is fixed, not found from every tick label's extent at each draw (a
        # third of the figure's drawing time)
        ax.set_title(f"{chr(65 + k)}: {MODE_TITLES.get(mode, mode)}", fontsize=10, y=1.0)
        if k // ncol == nrow - 1:
            ax.set_xlabel("push onset (% of gait cycle after right heel contact)")
        if k % ncol == 0:
            ax.set_ylabel("push force (N)")
        ax.set_xlim(0, 100)
    axes[0][0].legend(fontsize=7, loc="lower right")
    for k in range(len(modes), nrow * ncol):
        axes[k // ncol][k % ncol].set_visible(False)
    title = ds.attrs.get("title", "")
    more = f" (first {len(shown)} of {len(series)} series)" if len(series) > len(shown) else ""
    fig.suptitle(f"{title}{more}\n{ds.attrs.get('dtype', '')}, {ds.attrs.get('device', '')}, horizon "
                 f"{float(ds.attrs.get('horizon_s', np.nan)):g} s after the push", fontsize=9)
    _fixed_margins(fig, nrow)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# Fig. 6: responses to single pushes
# ------------------------------------------------------------------------------------------------

def _stick(ax, pts: np.ndarray, color, lw=0.8, alpha=1.0) -> None:
    """One stick figure from (10, 2) points in :data:`mjx_walker.walker.POINTS` order."""
    hat_top, hip = pts[0], pts[1]
    ax.plot([hip[0], hat_top[0]], [hip[1], hat_top[1]], color=color, lw=lw * 1.8, alpha=alpha)
    for leg in range(2):
        knee, ankle, heel, toe = pts[2 + 4 * leg: 6 + 4 * leg]
        c = color if leg == 0 else "0.6"
        ax.plot([hip[0], knee[0], ankle[0], heel[0], toe[0], ankle[0]],
                [hip[1], knee[1], ankle[1], heel[1], toe[1], ankle[1]], color=c, lw=lw, alpha=alpha)


def fig6(z: dict, doc: dict, path) -> None:
    """Paper Fig. 6: for each pushed case, a stick diagram around the push (every 0.1 s; the right leg
    dark) and below it the right-foot contact times as vertical bars, pushed under unpushed, with the
    push window marked. Reads ``response.npz`` / ``response.json`` only."""
    t = np.asarray(z["t"])
    cases = doc["cases"]
    n = len(cases)
    fig, axes = plt.subplots(2, n, figsize=(6.5 * n, 5.6), squeeze=False,
                             gridspec_kw={"height_ratios": [2.2, 1.0]})
    every = max(1, int(round(0.1 / float(t[1] - t[0]))))
    for j, c in enumerate(cases):
        i = j + 1
        t_on, dur = c["onset_s"], c["duration_s"]
        ax = axes[0][j]
        sel = np.flatnonzero((t >= t_on - 0.5) & (t <= t_on + 2.5))[::every]
        pts = np.asarray(z["points"])[i]
        for k in sel:
            pushing = t_on <= t[k] < t_on + dur
            _stick(ax, pts[k], "C3" if pushing else "k", lw=0.7, alpha=0.9)
        k0 = int(np.argmin(np.abs(t - t_on)))
        x0, y0 = pts[k0, 1]
        arrow = 0.25 * np.sign(c["magnitude_N"])
        ax.annotate("", xy=(x0 + arrow, y0 + 0.35), xytext=(x0, y0 + 0.35),
                    arrowprops=dict(arrowstyle="->", color="C3", lw=2))
        ax.set_aspect("equal")
        ax.set_ylim(-0.05, 1.45)
        ax.set_title(f"{chr(66 + j)}: {c['magnitude_N']:+g} N at {c['timing_pct']:g} % ({doc['reset']} reset): "
                     f"{c['outcome']}", fontsize=10)
        ax.set_xlabel("x (m)")
        ax2 = axes[1][j]
        lo, hi = t_on - 1.5, t_on + 6.0
        for row, (times, label) in enumerate(((c["unpushed_contact_times_s"], "unpushed"),
                                              (c["contact_times_s"], "pushed"))):
            tt = [x for x in times if lo <= x <= hi]
            ax2.vlines(tt, 1 - row - 0.4, 1 - row + 0.4, color="k" if row == 0 else "C0", lw=2)
        ax2.axvspan(t_on, t_on + dur, color="C3", alpha=0.3, label="push")
        ax2.set_yticks([1, 0], ["unpushed", "pushed"])
        ax2.set_xlim(lo, hi)
        ax2.set_ylim(-0.7, 1.7)
        ax2.set_xlabel("time from the steady heel contact (s)")
        shifts = ", ".join(f"{1000 * s:+.0f}" for s in c["contact_shift_s"][:4])
        ax2.set_title(f"right heel contacts; shift vs unpushed (ms): {shifts}", fontsize=9)
        ax2.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Response to a push ({doc['dtype']}, {doc['device']}; cycle {doc['steady']['cycle_s']:.3f} s)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


DERIVED_FILES = ("boundaries.csv", "fig5.png")
"""What :func:`write_derived` writes beside a results file."""


def write_derived(ds, out: str | Path) -> dict:
    """``boundaries.csv`` and ``fig5.png`` from a results Dataset (no simulation). Returns what each took
    (s: ``boundaries``, ``plot``)."""
    import time

    out = Path(out)
    t0 = time.perf_counter()
    csv_name, png_name = DERIVED_FILES
    rows = results.write_boundaries(ds, out / csv_name)
    t1 = time.perf_counter()
    fig5(ds, out / png_name, rows)
    return {"boundaries": t1 - t0, "plot": time.perf_counter() - t1}
