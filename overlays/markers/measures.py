"""Crack measures of a marker pair, with first-order uncertainty.

All measures are *relative* between the two markers of a pair, so they do not depend
on how the epoch was registered into the site frame (a registration error cannot
masquerade as crack motion):

- `distance_mm`: distance between the two square centres (barycentres of the
  corners).
- relative position `v = R_refᵀ (c_mov − c_ref)`, the moving marker's centre in the
  reference marker's frame; its change against the reference epoch is the
  displacement of the moving side relative to the reference side, and is expressed
  in the **crack frame** (site frame axes at the reference epoch):
  - `o` opening: in the wall plane, normal to the crack line, from the reference
    marker towards the moving one (positive = the crack opens);
  - `s` sliding: along the crack line (`s = n × o`);
  - `n` out-of-plane: the wall normal (mean of the two markers' z axes), outwards.
  The crack line is the nearest segment of the crack's `polyline` in site.toml,
  projected into the wall plane; without a polyline, `o` is the in-plane direction
  from the reference marker to the moving one.
- relative rotation `R_rel = R_refᵀ R_mov`; its change `ΔR = R_rel,e · R_rel,0ᵀ` as a
  rotation vector in the crack frame, degrees: [about o, about s, about n].

Uncertainty: the measure is a function of the two markers' poses; its Jacobian
(central differences in the pose perturbations of `maps.py`) carries the bundle
adjustment's joint covariance. Epoch and reference epoch are independent maps, so
their contributions add. The changes' σ is then scaled by CHANGE_SIGMA_SCALE
(measured on development data, below), and the σ of a scale change between the two
maps that the camera's response leaves (`_with_scale`) is added to Δdistance and the
displacement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from overlays.markers.maps import make_T, rodrigues

CHANGE_SIGMA_SCALE = 0.5
"""Factor on the propagated σ of every change (Δ distance, opening, sliding,
out-of-plane, rotation); the absolute distances keep theirs. The maps' covariance
is inflated for errors that are common to the photos of one epoch and never show in
the residuals (`maps.SIGMA0_INFLATION`); most of them come back at every epoch (the
same markers, camera, response and viewing geometry) and cancel in a change. Measured
on development data only — the plane-pair world's seed 1 (sRGB at full and half
resolution, two camera-height ranges) and the quick sample site (seed 0): the
changes' errors are 0.49 of their propagated σ (RMS of 273 components; 95 % of |z|
under 0.94), so with 0.5 the 95 % intervals hold 95 % of them there
(docs/markers.md, "Interval coverage"; reported on the world's seed 0)."""


@dataclass(frozen=True, kw_only=True)
class CrackFrame:
    """Axes of the crack frame, unit vectors in the site frame."""

    o: np.ndarray
    s: np.ndarray
    n: np.ndarray

    @property
    def R_site_crack(self) -> np.ndarray:
        return np.column_stack([self.o, self.s, self.n])


def crack_frame(
    T_site_ref: np.ndarray,
    T_site_mov: np.ndarray,
    polyline: tuple[tuple[float, float, float], ...] | list = (),
) -> CrackFrame:
    """Crack frame of a pair from its two marker poses (reference epoch, site frame)."""
    n = T_site_ref[:3, 2] + T_site_mov[:3, 2]
    n = n / np.linalg.norm(n)
    c_ref, c_mov = T_site_ref[:3, 3], T_site_mov[:3, 3]
    d = c_mov - c_ref
    o = None
    pts = np.asarray(polyline, float).reshape(-1, 3)
    if len(pts) >= 2:
        mid = 0.5 * (c_ref + c_mov)
        best, tangent = np.inf, None
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            ab = b - a
            L2 = float(ab @ ab)
            if L2 == 0:
                continue
            u = np.clip((mid - a) @ ab / L2, 0, 1)
            dist = float(np.linalg.norm(a + u * ab - mid))
            if dist < best:
                best, tangent = dist, ab
        if tangent is not None:
            t = tangent - (tangent @ n) * n
            if np.linalg.norm(t) > 1e-9:
                t = t / np.linalg.norm(t)
                o = np.cross(t, n)
    if o is None:
        o = d - (d @ n) * n
        if np.linalg.norm(o) < 1e-12:
            o = T_site_ref[:3, 0]
    o = o / np.linalg.norm(o)
    if o @ d < 0:
        o = -o
    s = np.cross(n, o)
    return CrackFrame(o=o, s=s, n=n)


def _perturb(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Pose perturbation of maps.py: R·exp([δ]×), t + dt."""
    return make_T(T[:3, :3] @ rodrigues(x[:3])[0], T[:3, 3] + x[3:])


def _rel(T_ref: np.ndarray, T_mov: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(distance m, v in ref frame m, R_rel)."""
    c_ref, c_mov = T_ref[:3, 3], T_mov[:3, 3]
    dist = float(np.linalg.norm(c_mov - c_ref))
    v = T_ref[:3, :3].T @ (c_mov - c_ref)
    R_rel = T_ref[:3, :3].T @ T_mov[:3, :3]
    return dist, v, R_rel


@dataclass(frozen=True, kw_only=True)
class PairMeasure:
    distance_mm: float
    distance_sigma_mm: float
    delta_distance_mm: float
    displacement_mm: np.ndarray
    """(3,) [opening, sliding, out-of-plane]."""
    displacement_sigma_mm: np.ndarray
    rotation_deg: np.ndarray
    """(3,) change of relative rotation, about [o, s, n]."""
    rotation_sigma_deg: np.ndarray
    delta_distance_sigma_mm: float


def _measure_vec(
    T_ref: np.ndarray,
    T_mov: np.ndarray,
    T0_ref: np.ndarray,
    T0_mov: np.ndarray,
    R_crack_ref0: np.ndarray,
) -> np.ndarray:
    """[distance, Δdistance, disp o,s,n, rot o,s,n] (mm, mm, mm×3, deg×3)."""
    d, v, Rr = _rel(T_ref, T_mov)
    d0, v0, Rr0 = _rel(T0_ref, T0_mov)
    # R_crack_ref0 = R_site_crackᵀ R_site_ref0: reference-marker frame → crack axes
    disp = R_crack_ref0 @ (v - v0)
    rot = Rotation.from_matrix(Rr @ Rr0.T).as_rotvec()
    rot = R_crack_ref0 @ rot
    return np.r_[d * 1e3, (d - d0) * 1e3, disp * 1e3, np.rad2deg(rot)]


def pair_measure(
    T_ref: np.ndarray,
    T_mov: np.ndarray,
    cov: np.ndarray,
    T0_ref: np.ndarray,
    T0_mov: np.ndarray,
    cov0: np.ndarray | None,
    frame: CrackFrame,
    T0_site_ref: np.ndarray,
    *,
    scale_sigma: float = 0.0,
) -> PairMeasure:
    """Measures of one pair at one epoch. T_*: poses in the epoch's (any) frame;
    cov: (12, 12) joint covariance of [ref, mov] perturbations; T0_*/cov0: the same at
    the reference epoch (cov0 None at the reference epoch itself: same map, so the
    deltas are 0 exactly); T0_site_ref: reference marker in the site frame at the
    reference epoch (orients the crack frame); scale_sigma: `_with_scale`."""
    R_crack_ref0 = frame.R_site_crack.T @ T0_site_ref[:3, :3]
    same = cov0 is None

    def f(x: np.ndarray, x0: np.ndarray) -> np.ndarray:
        a, b = _perturb(T_ref, x[:6]), _perturb(T_mov, x[6:])
        if same:
            a0, b0 = a, b
        else:
            a0, b0 = _perturb(T0_ref, x0[:6]), _perturb(T0_mov, x0[6:])
        return _measure_vec(a, b, a0, b0, R_crack_ref0)

    z = np.zeros(12)
    y = f(z, z)
    h = 1e-7
    J = np.empty((len(y), 12))
    J0 = np.empty((len(y), 12))
    for k in range(12):
        e = np.zeros(12)
        e[k] = h
        J[:, k] = (f(e, z) - f(-e, z)) / (2 * h)
        J0[:, k] = 0 if same else (f(z, e) - f(z, -e)) / (2 * h)
    C = J @ cov @ J.T
    if cov0 is not None:
        C = C + J0 @ cov0 @ J0.T
    v_crack_mm = R_crack_ref0 @ _rel(T_ref, T_mov)[1] * 1e3
    sig = _with_scale(np.sqrt(np.clip(np.diag(C), 0, None)), y[0], v_crack_mm, scale_sigma)
    return PairMeasure(
        distance_mm=float(y[0]),
        distance_sigma_mm=float(np.sqrt(J[0] @ cov @ J[0])),
        delta_distance_mm=float(y[1]),
        delta_distance_sigma_mm=float(sig[1]),
        displacement_mm=y[2:5],
        displacement_sigma_mm=sig[2:5],
        rotation_deg=y[5:8],
        rotation_sigma_deg=sig[5:8],
    )


def _with_scale(
    sig: np.ndarray, distance_mm: float, v_crack_mm: np.ndarray, scale_sigma: float
) -> np.ndarray:
    """The changes' σ (entries 1–7 of `_measure_vec`'s vector) scaled by
    CHANGE_SIGMA_SCALE, with the σ of a relative scale change of the epoch's map
    against the reference's (`scale_sigma`) added in quadrature: a common shift of
    every edge, which the camera's response leaves and which differs between the two
    epochs' photos, scales the map and so Δdistance by `distance·ε` and the
    displacement by `v·ε` (v the moving marker's centre relative to the reference
    one, crack axes); the rotations are unaffected. The absolute distance (entry 0)
    is left as it is."""
    out = sig.copy()
    out[1:] = sig[1:] * CHANGE_SIGMA_SCALE
    tone = np.abs(np.r_[distance_mm, v_crack_mm]) * scale_sigma
    out[1:5] = np.hypot(out[1:5], tone)
    return out


def true_measure(
    T_ref: np.ndarray,
    T_mov: np.ndarray,
    T0_ref: np.ndarray,
    T0_mov: np.ndarray,
    frame: CrackFrame,
) -> np.ndarray:
    """The same measures from exact poses (no uncertainty): [distance, Δdistance,
    opening, sliding, out-of-plane, rot o, rot s, rot n] — for evaluation."""
    return _measure_vec(T_ref, T_mov, T0_ref, T0_mov, frame.R_site_crack.T @ T0_ref[:3, :3])


def _corners(T: np.ndarray, size_m: float) -> np.ndarray:
    h = size_m / 2
    P = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    return P @ T[:3, :3].T + T[:3, 3]


def _kabsch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return make_T(R, cb - R @ ca)


def registered_pair_measure(
    pair: tuple[int, int],
    stable: list[int],
    sizes_m: dict[int, float],
    T_map: dict[int, np.ndarray],
    cov_map: np.ndarray,
    T0_site: dict[int, np.ndarray],
    cov0_site: np.ndarray,
    frame: CrackFrame,
    *,
    scale_sigma: float = 0.0,
) -> PairMeasure:
    """Measures of a pair whose reference marker sits on the stable block, in the frame
    of ALL the stable markers rather than of the reference marker alone.

    The epoch's map is registered (rigidly, corners) onto the stable markers'
    reference positions inside the measure, so the displacement is that of the moving
    marker relative to the whole stable block, `C ᵀ((c_mov − c_ref)_e − (c_mov −
    c_ref)_0)`, and the rotation change is the moving marker's, `Cᵀ·rotvec(R_mov,e
    R_mov,0ᵀ)`. A single 0.1 m marker's tilt is known to ~0.05–0.1°; the stable block's
    orientation, from markers metres apart, to a few thousandths of a degree — so this
    removes the reference marker's tilt noise from opening, sliding, out-of-plane and
    rotation. Same definitions as `pair_measure` when the reference marker is truly
    fixed to the stable block (which the registration residual checks).

    T_map / cov_map: epoch map poses and joint covariance over `ids = stable ∪ pair`
    (order: `sorted(ids)`); T0_site / cov0_site: the same at the reference epoch, site
    frame (translations in site axes); scale_sigma: `_with_scale`.
    """
    a, b = pair
    ids = sorted(set(stable) | {a, b})
    k = {m: i for i, m in enumerate(ids)}
    C = frame.R_site_crack

    def f(x: np.ndarray, x0: np.ndarray) -> np.ndarray:
        pe = {m: _perturb(T_map[m], x[6 * k[m] : 6 * k[m] + 6]) for m in ids}
        p0 = {m: _perturb(T0_site[m], x0[6 * k[m] : 6 * k[m] + 6]) for m in ids}
        A = np.concatenate([_corners(pe[m], sizes_m[m]) for m in stable])
        B = np.concatenate([_corners(p0[m], sizes_m[m]) for m in stable])
        T = _kabsch(A, B)
        ta, tb = T @ pe[a], T @ pe[b]
        v = tb[:3, 3] - ta[:3, 3]
        v0 = p0[b][:3, 3] - p0[a][:3, 3]
        d, d0 = np.linalg.norm(v), np.linalg.norm(v0)
        rot = C.T @ Rotation.from_matrix(tb[:3, :3] @ p0[b][:3, :3].T).as_rotvec()
        return np.r_[d * 1e3, (d - d0) * 1e3, C.T @ (v - v0) * 1e3, np.rad2deg(rot)]

    n = 6 * len(ids)
    z = np.zeros(n)
    y = f(z, z)
    J = np.empty((len(y), n))
    J0 = np.empty((len(y), n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1e-7
        J[:, i] = (f(e, z) - f(-e, z)) / 2e-7
        J0[:, i] = (f(z, e) - f(z, -e)) / 2e-7
    Cov = J @ cov_map @ J.T + J0 @ cov0_site @ J0.T
    v0 = T0_site[b][:3, 3] - T0_site[a][:3, 3]
    sig = _with_scale(np.sqrt(np.clip(np.diag(Cov), 0, None)), y[0], C.T @ v0 * 1e3, scale_sigma)
    return PairMeasure(
        distance_mm=float(y[0]),
        distance_sigma_mm=float(np.sqrt(max(J[0] @ cov_map @ J[0], 0))),
        delta_distance_mm=float(y[1]),
        delta_distance_sigma_mm=float(sig[1]),
        displacement_mm=y[2:5],
        displacement_sigma_mm=sig[2:5],
        rotation_deg=y[5:8],
        rotation_sigma_deg=sig[5:8],
    )
