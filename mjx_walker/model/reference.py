"""Reference kinematics (paper Sec. 3.2): Winter's Appendix A stride as a Fourier series of phase.

The stride runs from right heel contact (frame 28) to the next one (frame 97) of Winter (2009),
Appendix A (69.9 Hz, 0.987 s). Conversion to the model's convention (rad, anticlockwise of the
distal link positive, walking toward +x):

- hip: ``thigh`` (default) is the thigh's absolute angle from the downward vertical (Table A.3,
  thigh segment angle - 90 deg). The model's HAT is rigid and upright, while Winter's hip angle is
  measured against the rib-cage-to-hip marker line, which swings about +-10 deg; ``winter_hip`` uses
  Table A.4's hip angle as is. Both give flexion positive.
- knee: minus Table A.4's knee angle (Winter: flexion positive; model: flexion negative).
- ankle: Table A.4's ankle angle (dorsiflexion positive in both).

Phase 0 is heel contact of the leg; the left leg uses the same curves at its own phase (half a
cycle later when the oscillators are in anti-phase). Desired muscle lengths follow by eq. (1).
"""

from __future__ import annotations

import csv
import dataclasses
from functools import lru_cache
from importlib import resources

import numpy as np

from mjx_walker.config.walker_config import ReferenceConfig

HC_FRAME, NEXT_HC_FRAME, TO_FRAME = 28, 97, 70
"""Winter Appendix A events: right heel contact, next right heel contact, right toe-off."""


def _read_csv(name: str) -> dict[str, np.ndarray]:
    text = resources.files("mjx_walker.data").joinpath(name).read_text()
    rows = list(csv.DictReader(text.splitlines()))
    out = {}
    for k in rows[0]:
        try:
            out[k] = np.array([float(r[k]) if r[k] != "" else np.nan for r in rows])
        except ValueError:
            out[k] = np.array([r[k] for r in rows])
    return out


@lru_cache(maxsize=None)
def winter_stride(hip_source: str = "thigh") -> tuple[np.ndarray, np.ndarray]:
    """Measured joint angles over one stride in the model convention.

    Returns:
      (phase, angles): phase (70,) in [0, 2 pi] at frames 28..97; angles (70, 3) hip, knee, ankle, rad.
    """
    a4 = _read_csv("A4_joint_angular_kinematics.csv")
    a3 = _read_csv("A3_segment_kinematics.csv")
    sel = (a4["frame"] >= HC_FRAME) & (a4["frame"] <= NEXT_HC_FRAME)
    frames = a4["frame"][sel]
    phase = 2 * np.pi * (frames - HC_FRAME) / (NEXT_HC_FRAME - HC_FRAME)
    if hip_source == "thigh":
        hip = a3["thigh_theta_deg"][sel] - 90.0
    elif hip_source == "winter_hip":
        hip = a4["hip_theta_deg"][sel]
    else:
        raise ValueError(f"reference.hip_source = {hip_source!r}: must be 'thigh' or 'winter_hip'")
    angles = np.deg2rad(np.stack([hip, -a4["knee_theta_deg"][sel], a4["ankle_theta_deg"][sel]], axis=1))
    return phase, angles


def winter_duty_factor() -> float:
    """Right stance fraction of the Appendix A stride (0.609)."""
    return (TO_FRAME - HC_FRAME) / (NEXT_HC_FRAME - HC_FRAME)


def fourier_fit(phase: np.ndarray, y: np.ndarray, n: int) -> np.ndarray:
    """Least-squares periodic fit. Returns coefficients (2n+1, k): [a0, a1..an, b1..bn]."""
    k = np.arange(1, n + 1)
    A = np.concatenate([np.ones((phase.size, 1)), np.cos(np.outer(phase, k)), np.sin(np.outer(phase, k))], 1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return coef


@dataclasses.dataclass(frozen=True)
class ReferenceCurves:
    """Fourier coefficients (2n+1, 3) and the per-joint transform of ReferenceConfig (arrays (3,))."""

    coef: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    shift_rad: np.ndarray


@lru_cache(maxsize=None)
def _winter_fit(hip_source: str, n_harmonics: int) -> np.ndarray:
    """The Fourier fit of Winter's stride, once per source and order (a least-squares fit a calibration
    made 512 times a generation); callers get copies."""
    phase, ang = winter_stride(hip_source)
    return fourier_fit(phase, ang, n_harmonics)


def reference_curves(rc: ReferenceConfig) -> ReferenceCurves:
    return ReferenceCurves(
        coef=_winter_fit(rc.hip_source, rc.n_harmonics).copy(),
        offset=np.array([rc.offset_hip_rad, rc.offset_knee_rad, rc.offset_ankle_rad]),
        scale=np.array([rc.scale_hip, rc.scale_knee, rc.scale_ankle]),
        shift_rad=2 * np.pi * np.array([rc.shift_hip_cycle, rc.shift_knee_cycle, rc.shift_ankle_cycle]),
    )


def desired_angles(coef, offset, scale, shift_rad, phi, xp=np):
    """theta*_j(phi) and d theta*_j / d phi for each joint j. phi: (...,) -> (..., 3) each.

    Each joint is evaluated at its own shifted phase phi - shift_j; the mean (a0) is kept, the
    oscillation about it scaled, and the offset added.

    The harmonics cos(k x), sin(k x), k = 2..n, come from cos x and sin x by the angle-addition
    recurrence, not from 2 n sines and cosines: the same values to rounding (an error growing about
    linearly in k, below 1e-6 in float32 for the n = 8 harmonics used), for two of them a joint. In
    the fused kernel a sine is a polynomial of about 25 operations, and the 2 x 3 x 2 n of them were a
    quarter of the step.
    """
    ph = phi[..., None] - shift_rad  # (..., 3)
    n = (coef.shape[0] - 1) // 2
    a, b = coef[1:n + 1], coef[n + 1:]
    c1, s1 = xp.cos(ph), xp.sin(ph)
    c, s = c1, s1
    sum_c = sum_s = dsum_c = dsum_s = None
    for k in range(1, n + 1):
        if k > 1:
            c, s = c * c1 - s * s1, s * c1 + c * s1  # cos / sin of k x from those of (k - 1) x
        terms = (c * a[k - 1], s * b[k - 1], -s * (k * a[k - 1]), c * (k * b[k - 1]))
        if k == 1:
            sum_c, sum_s, dsum_c, dsum_s = terms
        else:  # in index order, as a sum over the harmonics would be
            sum_c, sum_s, dsum_c, dsum_s = (u + t for u, t in zip((sum_c, sum_s, dsum_c, dsum_s), terms))
    osc, dosc = sum_c + sum_s, dsum_c + dsum_s
    return coef[0] + offset + scale * osc, scale * dosc


@lru_cache(maxsize=None)
def normative() -> dict[str, np.ndarray]:
    """Winter normative mean and SD (BioMAC copy), 50 points per cycle, degrees / BW."""
    return _read_csv("winter_normal_gait_BioMAC.csv")


@lru_cache(maxsize=None)
def winter_cycle() -> dict[str, np.ndarray]:
    """Winter Appendix A derived cycle HCR28 -> HCR97 (angles deg, GRF in BW)."""
    return _read_csv("derived_gait_cycle_HCR28_to_HCR97.csv")


@lru_cache(maxsize=None)
def emg_onoff() -> dict[str, np.ndarray]:
    """Perry (1992) EMG on/off timing, % gait cycle."""
    return _read_csv("perry1992_emg_onoff_opensim.csv")


@lru_cache(maxsize=None)
def emg_envelopes() -> dict[str, np.ndarray]:
    """Rajagopal et al. (2016) measured EMG envelopes over one right stride, max-normalised."""
    return _read_csv("rajagopal2016_moco_emg_right_gait_cycle.csv")
