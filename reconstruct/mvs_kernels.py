"""Compiled inner loops of the CPU PatchMatch MVS (numba, multi-threaded with prange).

Conventions: images are (H, W) float32 grey levels 0-255, pixel (x, y) is the
centre of column x, row y (OpenCV); a hypothesis is a depth z (along the
reference camera's z axis) and a unit normal n in the reference camera's frame,
facing the camera (n · ray < 0). Source view j is described by
`A[j] = K_j R_j K_ref⁻¹` and `kt[j] = K_j t_j` (X_j = R_j X_ref + t_j): the plane
n · X = dp maps reference pixel q to  A q + kt (m · q),  m = K_ref⁻ᵀ n / dp.

The sweep is Gipuma's red-black checkerboard: every pixel of one colour reads
hypotheses only from pixels of the other colour, so the rows of a half-sweep run
in parallel without races.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

# the PyPI TBB is often older than numba wants (a warning at the first parallel call)
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]  # type: ignore[attr-defined]

_BIG = 2.0
"""Cost of an invalid hypothesis or view (1 − NCC lies in [0, 2])."""


@njit(cache=True, fastmath=True)
def _bilinear(img: np.ndarray, w: int, h: int, x: float, y: float) -> float:
    if x < 0.0 or y < 0.0 or x >= w - 1.0 or y >= h - 1.0:
        return -1.0
    x0 = int(x)
    y0 = int(y)
    ax = x - x0
    ay = y - y0
    return (1 - ay) * ((1 - ax) * img[y0, x0] + ax * img[y0, x0 + 1]) + ay * (
        (1 - ax) * img[y0 + 1, x0] + ax * img[y0 + 1, x0 + 1]
    )


@njit(cache=True, fastmath=True, parallel=True)
def window_stats(
    ref: np.ndarray, offs: np.ndarray, sigma_s: float, sigma_c: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilateral window weights (H, W, S) normalised to sum 1, weighted mean and
    standard deviation (H, W) of the reference around each pixel."""
    H, W = ref.shape
    S = offs.shape[0]
    wts = np.zeros((H, W, S), np.float32)
    mu = np.zeros((H, W), np.float32)
    sd = np.zeros((H, W), np.float32)
    for y in prange(H):
        for x in range(W):
            c = ref[y, x]
            tot = 0.0
            for k in range(S):
                qx = x + offs[k, 0]
                qy = y + offs[k, 1]
                if qx < 0 or qy < 0 or qx >= W or qy >= H:
                    continue
                d = ref[qy, qx] - c
                r2 = offs[k, 0] * offs[k, 0] + offs[k, 1] * offs[k, 1]
                wk = np.exp(-r2 / (2 * sigma_s * sigma_s) - d * d / (2 * sigma_c * sigma_c))
                wts[y, x, k] = wk
                tot += wk
            m = 0.0
            m2 = 0.0
            for k in range(S):
                wk = wts[y, x, k] / tot
                wts[y, x, k] = wk
                if wk > 0:
                    v = ref[y + offs[k, 1], x + offs[k, 0]]
                    m += wk * v
                    m2 += wk * v * v
            mu[y, x] = m
            sd[y, x] = np.sqrt(max(m2 - m * m, 0.0))
    return wts, mu, sd


@njit(cache=True, fastmath=True)
def _hyp_cost(
    x: int,
    y: int,
    z: float,
    n0: float,
    n1: float,
    n2: float,
    ref: np.ndarray,
    wts: np.ndarray,
    mu: np.ndarray,
    sd: np.ndarray,
    offs: np.ndarray,
    Kinv: np.ndarray,
    A: np.ndarray,
    kt: np.ndarray,
    srcs: np.ndarray,
    sizes: np.ndarray,
    R: np.ndarray,
    T: np.ndarray,
    KS: np.ndarray,
    KinvS: np.ndarray,
    dsrc: np.ndarray,
    use_geom: bool,
    geom_w: float,
    geom_max: float,
    best_k: int,
    min_sd: float,
    pz: np.ndarray,
    pn: np.ndarray,
    prior_w: float,
    prior_rel: float,
    prior_rad: float,
    costs: np.ndarray,
) -> float:
    """Aggregated cost of hypothesis (z, n) at pixel (x, y): mean of the best
    `best_k` views' 1 − weighted NCC (+ geom_w × capped reprojection error), plus
    `prior_w` × the planar prior's penalty where the prior (pz, pn) has a plane."""
    N = A.shape[0]
    S = offs.shape[0]
    rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
    ry = Kinv[1, 0] * x + Kinv[1, 1] * y + Kinv[1, 2]
    rz = Kinv[2, 0] * x + Kinv[2, 1] * y + Kinv[2, 2]
    dp = z * (n0 * rx + n1 * ry + n2 * rz)
    if z <= 0 or dp > -1e-9 * z:  # plane seen edge-on or from behind
        return _BIG
    # m = K⁻ᵀ n / dp
    m0 = (Kinv[0, 0] * n0 + Kinv[1, 0] * n1 + Kinv[2, 0] * n2) / dp
    m1 = (Kinv[0, 1] * n0 + Kinv[1, 1] * n1 + Kinv[2, 1] * n2) / dp
    m2 = (Kinv[0, 2] * n0 + Kinv[1, 2] * n1 + Kinv[2, 2] * n2) / dp
    sr = sd[y, x]
    informative = sr >= min_sd
    for j in range(N):
        w = sizes[j, 0]
        h = sizes[j, 1]
        # homography H = A + kt mᵀ
        h00 = A[j, 0, 0] + kt[j, 0] * m0
        h01 = A[j, 0, 1] + kt[j, 0] * m1
        h02 = A[j, 0, 2] + kt[j, 0] * m2
        h10 = A[j, 1, 0] + kt[j, 1] * m0
        h11 = A[j, 1, 1] + kt[j, 1] * m1
        h12 = A[j, 1, 2] + kt[j, 1] * m2
        h20 = A[j, 2, 0] + kt[j, 2] * m0
        h21 = A[j, 2, 1] + kt[j, 2] * m1
        h22 = A[j, 2, 2] + kt[j, 2] * m2
        img = srcs[j]
        s1 = 0.0
        s2 = 0.0
        sx = 0.0
        ok = True
        for k in range(S):
            wk = wts[y, x, k]
            if wk == 0:
                continue
            qx = x + offs[k, 0]
            qy = y + offs[k, 1]
            hx = h00 * qx + h01 * qy + h02
            hy = h10 * qx + h11 * qy + h12
            hw = h20 * qx + h21 * qy + h22
            if hw <= 0:
                ok = False
                break
            v = _bilinear(img, w, h, hx / hw, hy / hw)
            if v < 0:
                ok = False
                break
            s1 += wk * v
            s2 += wk * v * v
            sx += wk * v * ref[qy, qx]
        if not ok:
            costs[j] = _BIG
            continue
        vs = s2 - s1 * s1
        if informative and vs > min_sd * min_sd:
            ncc = (sx - s1 * mu[y, x]) / (np.sqrt(vs) * sr)
            c = 1.0 - min(max(ncc, -1.0), 1.0)
        else:
            c = 1.0  # no texture on one side: photometrically uninformative
        if use_geom:
            e = _reproj_err(z * rx, z * ry, z * rz, j, R, T, KS, KinvS, dsrc) / Kinv[0, 0]
            c += geom_w * min(e, geom_max)
        costs[j] = c
    # mean of the best_k smallest (insertion into a short sorted prefix)
    kk = min(best_k, N)
    tot = 0.0
    for i in range(kk):
        best = i
        for j in range(i + 1, N):
            if costs[j] < costs[best]:
                best = j
        tmp = costs[i]
        costs[i] = costs[best]
        costs[best] = tmp
        tot += costs[i]
    c = tot / kk
    if prior_w > 0:
        zp = pz[y, x]
        if zp > 0:
            c += prior_w * _prior_penalty(z, n0, n1, n2, zp, pn[y, x], prior_rel, prior_rad)
    return c


@njit(cache=True, fastmath=True)
def _prior_penalty(
    z: float,
    n0: float,
    n1: float,
    n2: float,
    zp: float,
    pn: np.ndarray,
    rel: float,
    rad: float,
) -> float:
    """ACMP's planar prior as a penalty in [0, 1]: 1 − Gaussian of the depth's
    relative distance to the prior plane (σ `rel`) × Gaussian of the normals' angle
    (σ `rad`, radians)."""
    dz = (z - zp) / (rel * zp)
    dot = n0 * pn[0] + n1 * pn[1] + n2 * pn[2]
    ang = np.arccos(min(max(dot, -1.0), 1.0)) / rad
    return 1.0 - np.exp(-0.5 * (dz * dz + ang * ang))


@njit(cache=True, fastmath=True)
def _reproj_err(
    X0: float,
    X1: float,
    X2: float,
    j: int,
    R: np.ndarray,
    T: np.ndarray,
    KS: np.ndarray,
    KinvS: np.ndarray,
    dsrc: np.ndarray,
) -> float:
    """Forward-backward reprojection error of reference point X (camera frame)
    through source view j's depth map, in normalised image units (1e3: none)."""
    cap = 1e3
    Y0 = R[j, 0, 0] * X0 + R[j, 0, 1] * X1 + R[j, 0, 2] * X2 + T[j, 0]
    Y1 = R[j, 1, 0] * X0 + R[j, 1, 1] * X1 + R[j, 1, 2] * X2 + T[j, 1]
    Y2 = R[j, 2, 0] * X0 + R[j, 2, 1] * X1 + R[j, 2, 2] * X2 + T[j, 2]
    if Y2 <= 0:
        return cap
    u = (KS[j, 0, 0] * Y0 + KS[j, 0, 1] * Y1 + KS[j, 0, 2] * Y2) / Y2
    v = (KS[j, 1, 0] * Y0 + KS[j, 1, 1] * Y1 + KS[j, 1, 2] * Y2) / Y2
    ui = int(u + 0.5)
    vi = int(v + 0.5)
    if ui < 0 or vi < 0 or ui >= dsrc.shape[2] or vi >= dsrc.shape[1]:
        return cap
    d = dsrc[j, vi, ui]
    if d <= 0:
        return cap
    # source pixel back-projected with its own depth, into the reference
    P0 = d * (KinvS[j, 0, 0] * ui + KinvS[j, 0, 1] * vi + KinvS[j, 0, 2])
    P1 = d * (KinvS[j, 1, 0] * ui + KinvS[j, 1, 1] * vi + KinvS[j, 1, 2])
    P2 = d * (KinvS[j, 2, 0] * ui + KinvS[j, 2, 1] * vi + KinvS[j, 2, 2])
    P0 -= T[j, 0]
    P1 -= T[j, 1]
    P2 -= T[j, 2]
    Q0 = R[j, 0, 0] * P0 + R[j, 1, 0] * P1 + R[j, 2, 0] * P2  # Rᵀ (P − t)
    Q1 = R[j, 0, 1] * P0 + R[j, 1, 1] * P1 + R[j, 2, 1] * P2
    Q2 = R[j, 0, 2] * P0 + R[j, 1, 2] * P1 + R[j, 2, 2] * P2
    if Q2 <= 0:
        return cap
    ex = Q0 / Q2 - X0 / X2
    ey = Q1 / Q2 - X1 / X2
    return np.sqrt(ex * ex + ey * ey)


@njit(cache=True)
def _random_normal(rx: float, ry: float, rz: float) -> tuple[float, float, float]:
    """A random unit normal facing the camera, within ~80° of the viewing ray."""
    rn = np.sqrt(rx * rx + ry * ry + rz * rz)
    for _ in range(20):
        a = np.random.normal()
        b = np.random.normal()
        c = np.random.normal()
        nn = np.sqrt(a * a + b * b + c * c)
        a /= nn
        b /= nn
        c /= nn
        dot = (a * rx + b * ry + c * rz) / rn
        if dot > 0:
            a, b, c, dot = -a, -b, -c, -dot
        if dot < -0.17:
            return a, b, c
    return -rx / rn, -ry / rn, -rz / rn


@njit(cache=True, parallel=True)
def random_init(
    depth: np.ndarray,
    normal: np.ndarray,
    Kinv: np.ndarray,
    dmin: float,
    dmax: float,
    seed: int,
) -> None:
    """Depth uniform in inverse depth over [dmin, dmax], random facing normals."""
    H, W = depth.shape
    for y in prange(H):
        np.random.seed(seed + y)
        for x in range(W):
            rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
            ry = Kinv[1, 0] * x + Kinv[1, 1] * y + Kinv[1, 2]
            rz = 1.0
            depth[y, x] = 1.0 / (1.0 / dmax + np.random.random() * (1.0 / dmin - 1.0 / dmax))
            a, b, c = _random_normal(rx, ry, rz)
            normal[y, x, 0] = a
            normal[y, x, 1] = b
            normal[y, x, 2] = c


@njit(cache=True, parallel=True, fastmath=True)
def evaluate_all(
    depth,
    normal,
    cost,
    ref,
    wts,
    mu,
    sd,
    offs,
    Kinv,
    A,
    kt,
    srcs,
    sizes,
    R,
    T,
    KS,
    KinvS,
    dsrc,
    use_geom,
    geom_w,
    geom_max,
    best_k,
    min_sd,
    pz,
    pn,
    prior_w,
    prior_rel,
    prior_rad,
) -> None:
    """Cost of every pixel's current hypothesis."""
    H, W = depth.shape
    for y in prange(H):
        costs = np.empty(A.shape[0])
        for x in range(W):
            cost[y, x] = _hyp_cost(
                x,
                y,
                depth[y, x],
                normal[y, x, 0],
                normal[y, x, 1],
                normal[y, x, 2],
                ref,
                wts,
                mu,
                sd,
                offs,
                Kinv,
                A,
                kt,
                srcs,
                sizes,
                R,
                T,
                KS,
                KinvS,
                dsrc,
                use_geom,
                geom_w,
                geom_max,
                best_k,
                min_sd,
                pz,
                pn,
                prior_w,
                prior_rel,
                prior_rad,
                costs,
            )


_DIRS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], np.int64)


@njit(cache=True, parallel=True, fastmath=True)
def sweep(
    color,
    depth,
    normal,
    cost,
    ref,
    wts,
    mu,
    sd,
    offs,
    Kinv,
    A,
    kt,
    srcs,
    sizes,
    R,
    T,
    KS,
    KinvS,
    dsrc,
    use_geom,
    geom_w,
    geom_max,
    best_k,
    min_sd,
    pz,
    pn,
    prior_w,
    prior_rel,
    prior_rad,
    dmin,
    dmax,
    pert,
    far,
    seed,
    flat_decay,
) -> None:
    """One half-sweep over the pixels of `color` (0 or 1): propagation from the
    other colour (per direction the nearest neighbour and the best of the far ones
    at odd distances 3 … `far`), then refinement (random and perturbed depth and
    normal, perturbation scale `pert`, and the planar prior's plane)."""
    H, W = depth.shape
    for y in prange(H):
        np.random.seed(seed + 7919 * y + color)
        costs = np.empty(A.shape[0])
        for x in range((y + color) % 2, W, 2):
            bz = depth[y, x]
            b0 = normal[y, x, 0]
            b1 = normal[y, x, 1]
            b2 = normal[y, x, 2]
            bc = cost[y, x]
            rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
            ry = Kinv[1, 0] * x + Kinv[1, 1] * y + Kinv[1, 2]
            rz = 1.0
            if sd[y, x] < min_sd:
                # no texture in the window: photo-consistency cannot choose, so the pixel
                # takes the plane of its best-supported neighbour, at that neighbour's cost
                # plus `flat_decay` per hop: far from any texture the cost passes
                # max_cost and the pixel is dropped (a hole, not an invented surface)
                cx = -1
                cy = -1
                cbest = bc - flat_decay
                for d in range(4):
                    for s in range(1, far + 1, 2):
                        ex = x + _DIRS[d, 0] * s
                        ey = y + _DIRS[d, 1] * s
                        if ex < 0 or ey < 0 or ex >= W or ey >= H:
                            break
                        if cost[ey, ex] < cbest:
                            cbest = cost[ey, ex]
                            cx = ex
                            cy = ey
                if cx >= 0:
                    n0 = normal[cy, cx, 0]
                    n1 = normal[cy, cx, 1]
                    n2 = normal[cy, cx, 2]
                    qx = Kinv[0, 0] * cx + Kinv[0, 1] * cy + Kinv[0, 2]
                    qy = Kinv[1, 0] * cx + Kinv[1, 1] * cy + Kinv[1, 2]
                    den = n0 * rx + n1 * ry + n2 * rz
                    if den < -1e-6:
                        z = depth[cy, cx] * (n0 * qx + n1 * qy + n2) / den
                        if dmin <= z <= dmax:
                            depth[y, x] = z
                            normal[y, x, 0] = n0
                            normal[y, x, 1] = n1
                            normal[y, x, 2] = n2
                            cost[y, x] = cbest + flat_decay
                continue
            for d in range(4):
                dx = _DIRS[d, 0]
                dy = _DIRS[d, 1]
                # per direction the neighbour at odd distance 1 … far with the best cost
                cx = -1
                cy = -1
                cbest = 1e9
                for s in range(1, far + 1, 2):
                    ex = x + dx * s
                    ey = y + dy * s
                    if ex < 0 or ey < 0 or ex >= W or ey >= H:
                        break
                    if cost[ey, ex] < cbest:
                        cbest = cost[ey, ex]
                        cx = ex
                        cy = ey
                if cx >= 0:
                    # the neighbour's plane, intersected with this pixel's ray
                    n0 = normal[cy, cx, 0]
                    n1 = normal[cy, cx, 1]
                    n2 = normal[cy, cx, 2]
                    zc = depth[cy, cx]
                    qx = Kinv[0, 0] * cx + Kinv[0, 1] * cy + Kinv[0, 2]
                    qy = Kinv[1, 0] * cx + Kinv[1, 1] * cy + Kinv[1, 2]
                    den = n0 * rx + n1 * ry + n2 * rz
                    if den > -1e-6:
                        continue
                    z = zc * (n0 * qx + n1 * qy + n2) / den
                    if z < dmin or z > dmax:
                        z = zc
                    if abs(z - bz) < 1e-6 * bz and n0 == b0 and n1 == b1 and n2 == b2:
                        continue  # the plane this pixel already has
                    c = _hyp_cost(
                        x,
                        y,
                        z,
                        n0,
                        n1,
                        n2,
                        ref,
                        wts,
                        mu,
                        sd,
                        offs,
                        Kinv,
                        A,
                        kt,
                        srcs,
                        sizes,
                        R,
                        T,
                        KS,
                        KinvS,
                        dsrc,
                        use_geom,
                        geom_w,
                        geom_max,
                        best_k,
                        min_sd,
                        pz,
                        pn,
                        prior_w,
                        prior_rel,
                        prior_rad,
                        costs,
                    )
                    if c < bc:
                        bz, b0, b1, b2, bc = z, n0, n1, n2, c
            # refinement: a random plane, the best one's depth or normal perturbed, and
            # the planar prior's plane where there is one
            n_try = 4 if prior_w > 0 and pz[y, x] > 0 else 3
            for t in range(n_try):
                if t == 3:
                    z = pz[y, x]
                    n0 = pn[y, x, 0]
                    n1 = pn[y, x, 1]
                    n2 = pn[y, x, 2]
                elif t == 0:
                    z = 1.0 / (1.0 / dmax + np.random.random() * (1.0 / dmin - 1.0 / dmax))
                    n0, n1, n2 = _random_normal(rx, ry, rz)
                else:
                    z = bz
                    n0, n1, n2 = b0, b1, b2
                    if t == 1:
                        z = bz * (1.0 + pert * 0.2 * (2 * np.random.random() - 1))
                    else:
                        n0 = b0 + pert * np.random.normal() * 0.3
                        n1 = b1 + pert * np.random.normal() * 0.3
                        n2 = b2 + pert * np.random.normal() * 0.3
                        nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                        n0 /= nn
                        n1 /= nn
                        n2 /= nn
                if z < dmin or z > dmax:
                    continue
                c = _hyp_cost(
                    x,
                    y,
                    z,
                    n0,
                    n1,
                    n2,
                    ref,
                    wts,
                    mu,
                    sd,
                    offs,
                    Kinv,
                    A,
                    kt,
                    srcs,
                    sizes,
                    R,
                    T,
                    KS,
                    KinvS,
                    dsrc,
                    use_geom,
                    geom_w,
                    geom_max,
                    best_k,
                    min_sd,
                    pz,
                    pn,
                    prior_w,
                    prior_rel,
                    prior_rad,
                    costs,
                )
                if c < bc:
                    bz, b0, b1, b2, bc = z, n0, n1, n2, c
            depth[y, x] = bz
            normal[y, x, 0] = b0
            normal[y, x, 1] = b1
            normal[y, x, 2] = b2
            cost[y, x] = bc


@njit(cache=True, fastmath=True)
def _rigid(T: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    return (
        T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3],
        T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3],
        T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3],
    )


@njit(cache=True, fastmath=True)
def _rot(T: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    return (
        T[0, 0] * x + T[0, 1] * y + T[0, 2] * z,
        T[1, 0] * x + T[1, 1] * y + T[1, 2] * z,
        T[2, 0] * x + T[2, 1] * y + T[2, 2] * z,
    )


@njit(cache=True, parallel=True, fastmath=True)
def fuse_view(
    depth,
    normal,
    K,
    Kinv,
    T_site_cam,
    T_cam_site,
    nb_depth,
    nb_normal,
    nb_used,
    nb_K,
    nb_Kinv,
    nb_T_cam_site,
    nb_T_site_cam,
    used,
    depth_rel,
    cos_normal,
    reproj_px,
    min_views,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fuse reference view pixels with the neighbours that agree (depth, normal,
    reprojection); free-space check: a point in front of what a neighbour sees
    there is a violation. Returns points (H, W, 3) and normals (H, W, 3), site
    frame, and a keep mask (H, W); marks the agreeing pixels used."""
    H, W = depth.shape
    N = nb_depth.shape[0]
    pts = np.zeros((H, W, 3), np.float32)
    nrm = np.zeros((H, W, 3), np.float32)
    keep = np.zeros((H, W), np.bool_)
    for y in prange(H):
        for x in range(W):
            z = depth[y, x]
            if z <= 0 or used[y, x]:
                continue
            c0 = z * (Kinv[0, 0] * x + Kinv[0, 2])
            c1 = z * (Kinv[1, 1] * y + Kinv[1, 2])
            X0, X1, X2 = _rigid(T_site_cam, c0, c1, z)
            w0, w1, w2 = _rot(T_site_cam, normal[y, x, 0], normal[y, x, 1], normal[y, x, 2])
            s0, s1, s2 = X0, X1, X2
            m0, m1, m2 = w0, w1, w2
            support = 0
            violation = 0
            for j in range(N):
                Y0, Y1, Y2 = _rigid(nb_T_cam_site[j], X0, X1, X2)
                if Y2 <= 0:
                    continue
                ui = int(nb_K[j, 0, 0] * Y0 / Y2 + nb_K[j, 0, 2] + 0.5)
                vi = int(nb_K[j, 1, 1] * Y1 / Y2 + nb_K[j, 1, 2] + 0.5)
                if ui < 0 or vi < 0 or ui >= nb_depth.shape[2] or vi >= nb_depth.shape[1]:
                    continue
                dj = nb_depth[j, vi, ui]
                if dj <= 0:
                    continue
                if abs(dj - Y2) <= depth_rel * dj:
                    # the neighbour's own point, back in the reference image
                    P0 = dj * (nb_Kinv[j, 0, 0] * ui + nb_Kinv[j, 0, 2])
                    P1 = dj * (nb_Kinv[j, 1, 1] * vi + nb_Kinv[j, 1, 2])
                    Q0, Q1, Q2 = _rigid(nb_T_site_cam[j], P0, P1, dj)
                    C0, C1, C2 = _rigid(T_cam_site, Q0, Q1, Q2)
                    if C2 <= 0:
                        continue
                    ex = K[0, 0] * C0 / C2 + K[0, 2] - x
                    ey = K[1, 1] * C1 / C2 + K[1, 2] - y
                    a0, a1, a2 = _rot(
                        nb_T_site_cam[j],
                        nb_normal[j, vi, ui, 0],
                        nb_normal[j, vi, ui, 1],
                        nb_normal[j, vi, ui, 2],
                    )
                    if (
                        ex * ex + ey * ey <= reproj_px * reproj_px
                        and a0 * w0 + a1 * w1 + a2 * w2 >= cos_normal
                    ):
                        support += 1
                        s0 += Q0
                        s1 += Q1
                        s2 += Q2
                        m0 += a0
                        m1 += a1
                        m2 += a2
                        nb_used[j, vi, ui] = True
                elif dj * (1 - 3 * depth_rel) > Y2:
                    violation += 1  # the point would hide what view j saw there
            if support >= min_views and violation <= support:
                keep[y, x] = True
                pts[y, x, 0] = s0 / (support + 1)
                pts[y, x, 1] = s1 / (support + 1)
                pts[y, x, 2] = s2 / (support + 1)
                nn = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
                nrm[y, x, 0] = m0 / nn
                nrm[y, x, 1] = m1 / nn
                nrm[y, x, 2] = m2 / nn
    return pts, nrm, keep
