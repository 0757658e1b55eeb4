"""Compiled (numba) CPU kernels of the mapper's hot path: one pass over the points, no temporaries.

Each kernel computes exactly what the vectorised numpy reference in :mod:`minequad.mapping.ops`
does (float64 arithmetic, float32 storage), point by point: projective association and the
point-to-plane normal equations of one ICP step, the keyframe update, the coverage check, the
re-rendering of a keyframe at a new origin, and the per-column rotation of a de-skewed sweep.
The projection is passed as plain arrays (see :func:`projection_args`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from minequad.mapping.geometry import Projection


def projection_args(pj: Projection) -> tuple:
    """(elevations, uniform, az0, az_step, cos_el, sin_el, cos_az, sin_az) as the kernels take them."""
    return (
        pj.elevations,
        pj._uniform_el,
        float(pj.azimuths[0]),
        float(pj.azimuths[0] - pj.azimuths[1]),
        pj.cos_el,
        pj.sin_el,
        pj.cos_az,
        pj.sin_az,
    )


@numba.njit(cache=True, inline="always")
def _pixel(x, y, z, el, uniform, az0, step, w):
    """Nearest pixel of a point: row, col, range, inside (as Projection.pixels), and the squared
    distance from the pixel centre in pixels."""
    h = el.shape[0]
    rng = math.sqrt(x * x + y * y + z * z)
    s = min(max(z / max(rng, 1e-9), -1.0), 1.0)
    e = math.asin(s)
    if uniform:
        rowf = (e - el[0]) / (el[1] - el[0])
    else:
        sign = -1.0 if el[0] > el[h - 1] else 1.0
        xv = sign * e
        j = 0
        while j < h - 2 and sign * el[j + 1] <= xv:
            j += 1
        x0, x1 = sign * el[j], sign * el[j + 1]
        rowf = j + (xv - x0) / (x1 - x0)
    colf = (az0 - math.atan2(y, x)) / step
    col = int(np.rint(colf)) % w
    row = min(max(int(np.rint(rowf)), 0), h - 1)
    ok = rowf > -0.5 and rowf < h - 0.5 and rng > 0
    off = (rowf - np.rint(rowf)) ** 2 + (colf - np.rint(colf)) ** 2
    return row, col, rng, ok, off


@numba.njit(cache=True, inline="always")
def _surface(depth, row, col, cos_el, sin_el, cos_az, sin_az, k, edge_rel):
    """Vertex and unit normal (facing the origin) at a pixel; a zero normal where none can be made."""
    h, w = depth.shape
    cl, cr = (col - k) % w, (col + k) % w
    ru, rd = max(row - 1, 0), min(row + 1, h - 1)
    d0 = np.float64(depth[row, col])
    dl, dr = np.float64(depth[row, cl]), np.float64(depth[row, cr])
    du, dd = np.float64(depth[ru, col]), np.float64(depth[rd, col])
    ce, se, ca, sa = cos_el[row], sin_el[row], cos_az[col], sin_az[col]
    vx, vy, vz = d0 * ce * ca, d0 * ce * sa, d0 * se
    ax = ce * (dr * cos_az[cr] - dl * cos_az[cl])
    ay = ce * (dr * sin_az[cr] - dl * sin_az[cl])
    az = se * (dr - dl)
    t = dd * cos_el[rd] - du * cos_el[ru]
    bx, by, bz = t * ca, t * sa, dd * sin_el[rd] - du * sin_el[ru]
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    lim = edge_rel * d0 + 0.05
    ok = (
        d0 > 0 and dl > 0 and dr > 0 and du > 0 and dd > 0 and ru != row and rd != row
        and abs(dl - d0) < lim and abs(dr - d0) < lim and abs(du - d0) < lim and abs(dd - d0) < lim
        and norm > 1e-12
    )
    if not ok:
        return vx, vy, vz, 0.0, 0.0, 0.0
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    if nx * vx + ny * vy + nz * vz > 0:
        nx, ny, nz = -nx, -ny, -nz
    return vx, vy, vz, nx, ny, nz


@numba.njit(cache=True)
def icp_normal_equations(src, t, depth, el, uniform, az0, step, cos_el, sin_el, cos_az, sin_az,
                         k, edge_rel, gate, huber, h_out, g_out):
    """Accumulate one robust Gauss-Newton step of point-to-plane ICP into ``h_out`` (6x6) and
    ``g_out`` (6,); returns (inliers, total weight, sum of squared residuals)."""
    w = depth.shape[1]
    h_out[:] = 0.0
    g_out[:] = 0.0
    gate2 = gate * gate
    n_in, wsum, e2 = 0, 0.0, 0.0
    for i in range(src.shape[0]):
        px, py, pz = np.float64(src[i, 0]), np.float64(src[i, 1]), np.float64(src[i, 2])
        qx = t[0, 0] * px + t[0, 1] * py + t[0, 2] * pz + t[0, 3]
        qy = t[1, 0] * px + t[1, 1] * py + t[1, 2] * pz + t[1, 3]
        qz = t[2, 0] * px + t[2, 1] * py + t[2, 2] * pz + t[2, 3]
        row, col, _, ok, _ = _pixel(qx, qy, qz, el, uniform, az0, step, w)
        if not ok:
            continue
        vx, vy, vz, nx, ny, nz = _surface(depth, row, col, cos_el, sin_el, cos_az, sin_az, k, edge_rel)
        if abs(nx) + abs(ny) + abs(nz) <= 0:
            continue
        dx, dy, dz = qx - vx, qy - vy, qz - vz
        if dx * dx + dy * dy + dz * dz >= gate2:
            continue
        e = nx * dx + ny * dy + nz * dz
        a = abs(e)
        wt = 1.0 if a <= huber else huber / max(a, 1e-12)
        jac = (qy * nz - qz * ny, qz * nx - qx * nz, qx * ny - qy * nx, nx, ny, nz)
        for r in range(6):
            wr = wt * jac[r]
            g_out[r] += wr * e
            for c in range(r, 6):
                h_out[r, c] += wr * jac[c]
        n_in += 1
        wsum += wt
        e2 += e * e
    for r in range(6):
        for c in range(r):
            h_out[r, c] = h_out[c, r]
    return n_in, wsum, e2


@numba.njit(cache=True)
def coverage(points, t, depth, el, uniform, az0, step, agree_abs, agree_rel):
    """Fraction of points (moved by ``t``) the keyframe represents: a known range there that agrees."""
    n = points.shape[0]
    if n == 0:
        return 0.0
    w = depth.shape[1]
    good = 0
    for i in range(n):
        px, py, pz = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        qx = t[0, 0] * px + t[0, 1] * py + t[0, 2] * pz + t[0, 3]
        qy = t[1, 0] * px + t[1, 1] * py + t[1, 2] * pz + t[1, 3]
        qz = t[2, 0] * px + t[2, 1] * py + t[2, 2] * pz + t[2, 3]
        row, col, rng, ok, _ = _pixel(qx, qy, qz, el, uniform, az0, step, w)
        d = np.float64(depth[row, col])
        if ok and d > 0 and abs(rng - d) <= 3.0 * max(agree_abs, agree_rel * d):
            good += 1
    return good / n


@numba.njit(cache=True)
def integrate(points, t, depth, conf, el, uniform, az0, step, cos_el, sin_el, cos_az, sin_az,
              k, edge_rel, agree_abs, agree_rel, max_conf, slot, best):
    """The keyframe update (see Keyframe.integrate) in place on ``depth`` and ``conf``; ``slot``
    (int64) and ``best`` (float64) are scratch arrays of depth.size. Returns counts (new, agree,
    disagree, replaced)."""
    h, w = depth.shape
    n = points.shape[0]
    q = np.empty((n, 3))
    lin = np.empty(n, np.int64)
    rg = np.empty(n)
    m = 0
    slot[:] = -1
    best[:] = np.inf
    for i in range(n):
        px, py, pz = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        qx = t[0, 0] * px + t[0, 1] * py + t[0, 2] * pz + t[0, 3]
        qy = t[1, 0] * px + t[1, 1] * py + t[1, 2] * pz + t[1, 3]
        qz = t[2, 0] * px + t[2, 1] * py + t[2, 2] * pz + t[2, 3]
        row, col, rng, ok, off = _pixel(qx, qy, qz, el, uniform, az0, step, w)
        if not ok:
            continue
        q[m, 0], q[m, 1], q[m, 2] = qx, qy, qz
        p = row * w + col
        lin[m] = p
        rg[m] = rng
        if off < best[p]:  # the observation nearest the pixel's centre ray wins (the first of a tie)
            best[p] = off
            slot[p] = m
        m += 1
    # All new values come from the keyframe as it was (normals included), then are written.
    px_out = np.empty(m, np.int64)
    d_new = np.empty(m)
    c_new = np.empty(m)
    n_win, n_new, n_agree, n_dis, n_gone = 0, 0, 0, 0, 0
    for j in range(m):
        p = lin[j]
        if slot[p] != j:
            continue
        row, col = p // w, p % w
        _, _, _, nx, ny, nz = _surface(depth, row, col, cos_el, sin_el, cos_az, sin_az, k, edge_rel)
        ce = cos_el[row]
        ux, uy, uz = ce * cos_az[col], ce * sin_az[col], sin_el[row]
        nu = nx * ux + ny * uy + nz * uz
        r = rg[j]
        if abs(nu) > 0.05:  # slide along the stored surface's plane to the pixel's own ray
            rc = (nx * q[j, 0] + ny * q[j, 1] + nz * q[j, 2]) / nu
            if np.isfinite(rc) and rc > 0 and abs(rc - r) <= 0.5:
                r = rc
        d, c = np.float64(depth[row, col]), np.float64(conf[row, col])
        if c <= 0:
            dn, cn = r, 1.0
            n_new += 1
        elif abs(r - d) <= max(agree_abs, agree_rel * d):
            dn, cn = (c * d + r) / (c + 1.0), min(c + 1.0, max_conf)
            n_agree += 1
        else:
            dn, cn = d, c - 1.0
            n_dis += 1
            if cn <= 0:  # contradicted until no confidence is left: take the new range
                dn, cn = r, 1.0
                n_gone += 1
        px_out[n_win], d_new[n_win], c_new[n_win] = p, dn, cn
        n_win += 1
    for j in range(n_win):
        row, col = px_out[j] // w, px_out[j] % w
        depth[row, col] = d_new[j]
        conf[row, col] = c_new[j]
    return n_new, n_agree, n_dis, n_gone


@numba.njit(cache=True)
def reproject(depth_o, conf_o, t, depth, conf, el, uniform, az0, step, cos_el, sin_el, cos_az, sin_az,
              k, edge_rel, dmin):
    """Render the keyframe (``depth_o``, ``conf_o``) into an empty one whose frame maps into it by
    ``inv(t)`` (``t``: new from old): nearest surface per pixel, range along the new pixel ray,
    confidence halved. ``dmin`` is a float64 scratch of depth.size."""
    h, w = depth_o.shape
    dmin[:] = np.inf
    n = 0
    for row in range(h):
        for col in range(w):
            if depth_o[row, col] > 0:
                n += 1
    pts = np.empty((n, 3))
    nrm = np.empty((n, 3))
    lin = np.full(n, -1, np.int64)
    rg = np.empty(n)
    cf = np.empty(n)
    i = 0
    for row in range(h):
        for col in range(w):
            if depth_o[row, col] <= 0:
                continue
            vx, vy, vz, nx, ny, nz = _surface(depth_o, row, col, cos_el, sin_el, cos_az, sin_az, k, edge_rel)
            qx = t[0, 0] * vx + t[0, 1] * vy + t[0, 2] * vz + t[0, 3]
            qy = t[1, 0] * vx + t[1, 1] * vy + t[1, 2] * vz + t[1, 3]
            qz = t[2, 0] * vx + t[2, 1] * vy + t[2, 2] * vz + t[2, 3]
            pts[i, 0], pts[i, 1], pts[i, 2] = qx, qy, qz
            nrm[i, 0] = t[0, 0] * nx + t[0, 1] * ny + t[0, 2] * nz
            nrm[i, 1] = t[1, 0] * nx + t[1, 1] * ny + t[1, 2] * nz
            nrm[i, 2] = t[2, 0] * nx + t[2, 1] * ny + t[2, 2] * nz
            cf[i] = conf_o[row, col]
            r2, c2, rng, ok, _ = _pixel(qx, qy, qz, el, uniform, az0, step, w)
            if ok:
                p = r2 * w + c2
                lin[i] = p
                rg[i] = rng
                if rng < dmin[p]:
                    dmin[p] = rng
            i += 1
    depth[:] = 0
    conf[:] = 0
    for i in range(n):
        p = lin[i]
        if p < 0 or rg[i] != dmin[p] or conf[p // w, p % w] > 0:
            continue  # not the nearest inherited surface of its pixel, or a tie already taken
        row, col = p // w, p % w
        ce = cos_el[row]
        ux, uy, uz = ce * cos_az[col], ce * sin_az[col], sin_el[row]
        nu = nrm[i, 0] * ux + nrm[i, 1] * uy + nrm[i, 2] * uz
        r = rg[i]
        rc = r
        if abs(nu) > 0.05:
            rc = (nrm[i, 0] * pts[i, 0] + nrm[i, 1] * pts[i, 1] + nrm[i, 2] * pts[i, 2]) / nu
            if not np.isfinite(rc) or rc <= 0 or abs(rc - r) > 0.5:
                rc = r
        depth[row, col] = rc
        conf[row, col] = max(math.floor(cf[i] / 2.0), 1.0)  # inherited ranges count for less


@numba.njit(cache=True)
def rotate_columns(directions, ranges, mats, velocity, dt, out):
    """out[r, c] = mats[c] @ (directions[r, c] * ranges[r, c]) + velocity * dt[c] (float64 math)."""
    h, w = ranges.shape
    for c in range(w):
        m = mats[c]
        tx, ty, tz = velocity[0] * dt[c], velocity[1] * dt[c], velocity[2] * dt[c]
        for r in range(h):
            rr = np.float64(ranges[r, c])
            x, y, z = directions[r, c, 0] * rr, directions[r, c, 1] * rr, directions[r, c, 2] * rr
            out[r, c, 0] = m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + tx
            out[r, c, 1] = m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + ty
            out[r, c, 2] = m[2, 0] * x + m[2, 1] * y + m[2, 2] * z + tz
