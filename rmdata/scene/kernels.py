"""The scene table's inner loops over points and pixels, compiled with numba: the box fit's (``rmdata.scene.fit``) and
a part's outline in the image (``rmdata.sim.view.Outline``).

A part's fit runs a few dozen small array steps per candidate frame (a 2-D convex hull, a minimum-area rectangle, a
box's face distances, an ellipsoid's distances); through numpy each step costs its call set-up, a few microseconds,
whatever the size, and a fit of a thousand points took ~1.7 ms, a third of what rmdata adds to a simulator round.
Here each is one loop over the points (~0.65 ms a fit), and the medians a selection (``median``: the same order
statistics as numpy's partition, so the same numbers).

What ``rmdata.scene.fit`` keeps: the PCA, the small eigen-decompositions and solves (numpy's LAPACK, as before), the
choice among candidate frames and the labelling of the axes. These kernels only compute, with the formulas the
numpy code had; ``tests/scene/test_kernels.py`` holds them to that code, written out there.

Compiled on first use (~8-12 s, once per machine: ``rmdata doctor``, which the setup script runs, does it) and cached
beside this file (numba's ``cache=True``; a read-only install caches in the user's cache folder); a process then
loads them in ~0.4 s, which ``warm`` makes part of a simulator's start-up.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def _compiled(fn):
    """``fn`` compiled in nopython mode, its machine code cached on disk; where no cache folder is writable (a
    read-only install without a user cache folder, where numba refuses ``cache=True``), compiled once per process."""
    try:
        return njit(cache=True)(fn)
    except RuntimeError:
        return njit(fn)


def convex_hull(xy: np.ndarray) -> np.ndarray:
    """Indices into ``xy`` (N, 2) of its convex hull's vertices, counter-clockwise from the lowest-leftmost point,
    without points on an edge (Andrew's monotone chain). Fewer than 3 distinct points give those points."""
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    return _chain(xy, _sorted_xy(xy, _hull_candidates(xy)))


@_compiled
def _chain(xy: np.ndarray, order: np.ndarray) -> np.ndarray:
    """The monotone chain over the points ``order`` lists, sorted by x then y."""
    n = order.shape[0]
    hull = np.empty(2 * n + 1, np.int64)
    k = 0
    for i in range(n):  # lower chain
        p = order[i]
        while k >= 2 and _turn(xy, hull[k - 2], hull[k - 1], p) <= 0.0:
            k -= 1
        hull[k] = p
        k += 1
    lower = k + 1
    for i in range(n - 2, -1, -1):  # upper chain
        p = order[i]
        while k >= lower and _turn(xy, hull[k - 2], hull[k - 1], p) <= 0.0:
            k -= 1
        hull[k] = p
        k += 1
    k = max(k - 1, 1)  # the last point is the first
    if k == 2 and xy[hull[0], 0] == xy[hull[1], 0] and xy[hull[0], 1] == xy[hull[1], 1]:
        k = 1
    return hull[:k].copy()


@_compiled
def _hull_candidates(xy: np.ndarray) -> np.ndarray:
    """Indices of the points that can be hull vertices: all but those strictly inside the polygon of the extreme
    points along x, y, x + y and x - y (Akl-Toussaint), which the hull contains. Points within rounding of the
    polygon's edges are kept, so no vertex is lost, and the hull (its vertices from the lowest-leftmost on) is the
    same; the sort that follows then takes a fraction of the points."""
    n = xy.shape[0]
    # argmin x, argmin x + y, argmin y, argmax x - y, argmax x, argmax x + y, argmax y, argmin x - y: each running
    # extreme kept with its value (the same sums and comparisons as against the point it came from), first wins
    ext = np.zeros(8, np.int64)
    x, y = xy[0, 0], xy[0, 1]
    v0, v1, v2, v3, v4, v5, v6, v7 = x, x + y, y, x - y, x, x + y, y, x - y
    scale = max(abs(x), abs(y))
    for j in range(1, n):
        x, y = xy[j, 0], xy[j, 1]
        s, d = x + y, x - y
        if x < v0:
            v0, ext[0] = x, j
        if s < v1:
            v1, ext[1] = s, j
        if y < v2:
            v2, ext[2] = y, j
        if d > v3:
            v3, ext[3] = d, j
        if x > v4:
            v4, ext[4] = x, j
        if s > v5:
            v5, ext[5] = s, j
        if y > v6:
            v6, ext[6] = y, j
        if d < v7:
            v7, ext[7] = d, j
        scale = max(scale, abs(x), abs(y))
    ring = np.empty(8, np.int64)  # counter-clockwise, without repeats
    m = 0
    for i in range(8):
        if m == 0 or (ext[i] != ring[m - 1] and ext[i] != ring[0]):
            ring[m] = ext[i]
            m += 1
    if m < 3:
        return np.arange(n)
    tol = 1e-9 * scale * scale
    # Each edge a -> b as a's coordinates and b - a: ``_turn(a, b, point)``'s very differences and products.
    ax, ay, ex, ey = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for i in range(m):
        a, b = ring[i], ring[(i + 1) % m]
        ax[i], ay[i] = xy[a, 0], xy[a, 1]
        ex[i], ey[i] = xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1]
    keep = np.empty(n, np.int64)
    k = 0
    for j in range(n):
        x, y = xy[j, 0], xy[j, 1]
        for i in range(m):
            if ex[i] * (y - ay[i]) - ey[i] * (x - ax[i]) <= tol:
                keep[k] = j
                k += 1
                break
    return keep[:k].copy()


@_compiled
def _turn(xy: np.ndarray, a: int, b: int, c: int) -> float:
    return ((xy[b, 0] - xy[a, 0]) * (xy[c, 1] - xy[a, 1])
            - (xy[b, 1] - xy[a, 1]) * (xy[c, 0] - xy[a, 0]))


def min_area_rect_direction(xy: np.ndarray) -> tuple[float, float]:
    """The direction (unit, 2-D) of the longer side of the smallest rectangle around ``xy`` (N, 2): over the hull's
    edges, each edge's rectangle; the first of equal areas (within 1e-15) as the edges go round; (1, 0) when no
    edge has a length. ``rect_frame`` composes the same pieces in one call; this and ``convex_hull`` expose them
    on their own (their tests hold them to scipy's hull)."""
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    return _rect_direction(xy, convex_hull(xy))


@_compiled
def _rect_direction(xy: np.ndarray, hull: np.ndarray) -> tuple[float, float]:
    h = hull.shape[0]
    areas = np.empty(h)
    areas[:] = np.inf
    du = np.zeros(h)
    dv = np.zeros(h)
    ux = np.zeros(h)
    uy = np.zeros(h)
    for i in range(h):
        a, b = hull[i], hull[(i + 1) % h]
        ex, ey = xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1]
        length = math.sqrt(ex * ex + ey * ey)
        if length < 1e-12:
            continue
        ux[i], uy[i] = ex / length, ey / length
        amin = bmin = np.inf
        amax = bmax = -np.inf
        for j in range(h):
            px, py = xy[hull[j], 0], xy[hull[j], 1]
            s = ux[i] * px + uy[i] * py
            t = -uy[i] * px + ux[i] * py
            amin, amax = min(amin, s), max(amax, s)
            bmin, bmax = min(bmin, t), max(bmax, t)
        du[i], dv[i] = amax - amin, bmax - bmin
        areas[i] = du[i] * dv[i]
    best = areas.min()
    if not best < np.inf:
        return 1.0, 0.0
    for i in range(h):
        if areas[i] <= best + 1e-15:
            if du[i] >= dv[i]:
                return ux[i], uy[i]
            return -uy[i], ux[i]
    return 1.0, 0.0


@_compiled
def median(x: np.ndarray) -> float:
    """``np.median`` of a 1-D finite array, to the bit: its middle entry, or the mean of its two middle entries (the
    same order statistics, found by selection in a copy: Wirth's algorithm, then the largest entry below)."""
    a = x.copy()
    n = a.shape[0]
    h = n // 2
    lo, hi = 0, n - 1
    while lo < hi:
        pivot = a[h]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while pivot < a[j]:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if j < h:
            lo = i
        if h < i:
            hi = j
    if n % 2:
        return a[h]
    below = a[0]
    for i in range(1, h):
        below = max(below, a[i])
    return (below + a[h]) / 2


@_compiled
def box_faces(local: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """For a cloud in a box frame, ``local`` (3, N): the tight box's low and high corners, and the median of the
    points' distances to their nearest face (how well the box's faces fit the cloud)."""
    n = local.shape[1]
    lo = np.empty(3)
    hi = np.empty(3)
    for k in range(3):
        lo[k], hi[k] = local[k].min(), local[k].max()
    dist = np.empty(n)
    for j in range(n):
        d = np.inf
        for k in range(3):
            d = min(d, min(local[k, j] - lo[k], hi[k] - local[k, j]))
        dist[j] = d
    return lo, hi, median(dist)


@_compiled
def _sorted_xy(xy: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``idx`` ordered by x, then y, of ``xy`` (a bottom-up merge sort: numba's own argsort compiles for seconds)."""
    n = idx.shape[0]
    a = idx.copy()
    b = np.empty_like(a)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid, hi = min(lo + width, n), min(lo + 2 * width, n)
            i, j, k = lo, mid, lo
            while i < mid and j < hi:
                p, q = a[i], a[j]
                if xy[q, 0] < xy[p, 0] or (xy[q, 0] == xy[p, 0] and xy[q, 1] < xy[p, 1]):
                    b[k] = q
                    j += 1
                else:
                    b[k] = p
                    i += 1
                k += 1
            while i < mid:
                b[k] = a[i]
                i += 1
                k += 1
            while j < hi:
                b[k] = a[j]
                j += 1
                k += 1
        a, b = b, a
        width *= 2
    return a


@_compiled
def rect_frame(centered: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The frame (rows) of the minimum-area rectangle around the points ``centered`` (N, 3) projected on the plane
    perpendicular to ``normal`` (unit): its long side, its short side (normal x long side), the normal; the
    rectangle as ``min_area_rect_direction`` finds it, in one call."""
    n0, n1, n2 = normal[0], normal[1], normal[2]
    e1 = np.array([n1 * 0.0 - n2 * 0.0, n2 * 1.0 - n0 * 0.0, n0 * 0.0 - n1 * 1.0])  # normal x (1, 0, 0)
    if math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]) < 1e-6:
        e1 = np.array([n1 * 0.0 - n2 * 1.0, n2 * 0.0 - n0 * 0.0, n0 * 1.0 - n1 * 0.0])  # normal x (0, 1, 0)
    e1 /= math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e2 = np.array([n1 * e1[2] - n2 * e1[1], n2 * e1[0] - n0 * e1[2], n0 * e1[1] - n1 * e1[0]])
    m = centered.shape[0]
    xy = np.empty((m, 2))
    for j in range(m):
        p0, p1, p2 = centered[j, 0], centered[j, 1], centered[j, 2]
        xy[j, 0] = p0 * e1[0] + p1 * e1[1] + p2 * e1[2]
        xy[j, 1] = p0 * e2[0] + p1 * e2[1] + p2 * e2[2]
    hull = _chain(xy, _sorted_xy(xy, _hull_candidates(xy)))
    dx, dy = _rect_direction(xy, hull)
    a = dx * e1 + dy * e2
    a = a - normal * (a[0] * n0 + a[1] * n1 + a[2] * n2)
    a /= math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    frame = np.empty((3, 3))
    frame[0] = a
    frame[1, 0], frame[1, 1], frame[1, 2] = n1 * a[2] - n2 * a[1], n2 * a[0] - n0 * a[2], n0 * a[1] - n1 * a[0]
    frame[2] = normal
    return frame


@_compiled
def share_in_box(points: np.ndarray, center: np.ndarray, frame: np.ndarray, half: np.ndarray) -> float:
    """Share of ``points`` (N, 3; N > 0) whose offset from ``center`` lies within ``half`` along each row of
    ``frame`` (``rmdata.scene.fit.share_inside``)."""
    n = points.shape[0]
    inside = 0
    for j in range(n):
        d0, d1, d2 = points[j, 0] - center[0], points[j, 1] - center[1], points[j, 2] - center[2]
        ok = True
        for k in range(3):
            if not abs(d0 * frame[k, 0] + d1 * frame[k, 1] + d2 * frame[k, 2]) <= half[k]:
                ok = False
                break
        inside += ok
    return inside / n


@_compiled
def masked_rays(depth: np.ndarray, mask: np.ndarray, y0: int, y1: int, x0: int, x1: int, fx: float, fy: float,
                cx: float, cy: float, t: np.ndarray) -> np.ndarray:
    """``rmdata.sim.simulator.deproject`` up to its rotation: for each pixel of ``mask`` with depth > 0 in the window
    (rows y0:y1, columns x0:x1), row by row, its camera-frame point ((u + 0.5 - cx) z / fx, (v + 0.5 - cy) z / fy,
    z) less ``t``, with numpy's operations in numpy's order."""
    n = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mask[y, x] and depth[y, x] > 0:
                n += 1
    out = np.empty((n, 3))
    j = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mask[y, x] and depth[y, x] > 0:
                z = depth[y, x]
                out[j, 0] = (x + 0.5 - cx) * z / fx - t[0]
                out[j, 1] = (y + 0.5 - cy) * z / fy - t[1]
                out[j, 2] = z - t[2]
                j += 1
    return out


@_compiled
def quadric_gram(u: np.ndarray) -> np.ndarray:
    """M^T M of the design matrix [x², y², xy, z², x, y, z, 1] of the points ``u`` (N, 3), summed point by point
    rather than built (N x 8): the normal matrix of ``rmdata.scene.fit._upright_ellipsoid``'s algebraic fit."""
    G = np.zeros((8, 8))
    row = np.empty(8)
    for j in range(u.shape[0]):
        x, y, z = u[j, 0], u[j, 1], u[j, 2]
        row[0], row[1], row[2], row[3] = x * x, y * y, x * y, z * z
        row[4], row[5], row[6], row[7] = x, y, z, 1.0
        for a in range(8):
            for b in range(a, 8):
                G[a, b] += row[a] * row[b]
    for a in range(8):
        for b in range(a):
            G[a, b] = G[b, a]
    return G


@_compiled
def quadric_distances(u: np.ndarray, A: np.ndarray, c0: np.ndarray, K: float) -> np.ndarray:
    """Each point's first-order (Sampson) distance to the quadric (u - c0)^T A (u - c0) = K: |q - K| / |grad q|."""
    n = u.shape[0]
    dist = np.empty(n)
    for j in range(n):
        d0, d1, d2 = u[j, 0] - c0[0], u[j, 1] - c0[1], u[j, 2] - c0[2]
        g0 = d0 * A[0, 0] + d1 * A[1, 0] + d2 * A[2, 0]
        g1 = d0 * A[0, 1] + d1 * A[1, 1] + d2 * A[2, 1]
        g2 = d0 * A[0, 2] + d1 * A[1, 2] + d2 * A[2, 2]
        grad = 2 * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        dist[j] = abs(g0 * d0 + g1 * d1 + g2 * d2 - K) / max(grad, 1e-12)
    return dist


@_compiled
def spans(points: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The extent (max - min) of ``points`` (N, 3) along each row of ``frame`` (3, 3)."""
    out = np.empty(3)
    for k in range(3):
        lo, hi = np.inf, -np.inf
        for j in range(points.shape[0]):
            v = points[j, 0] * frame[k, 0] + points[j, 1] * frame[k, 1] + points[j, 2] * frame[k, 2]
            lo, hi = min(lo, v), max(hi, v)
        out[k] = hi - lo
    return out


@_compiled
def outline_ring(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray,
                 ring: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, int, bool, tuple[int, int, int, int]]:
    """A mask's outline in a frame (``rmdata.sim.view.Outline``): the pixels within ``ring`` steps of the mask (4-
    neighbour, i.e. city-block distance) outside it, counted; and at those with depth > 0, in row order, their
    segmentation id, their depth, and the largest depth of the mask's pixels within ``ring`` in x and y (the square
    window), 0 where none. Only the mask's bounding box, widened by 2 ``ring`` + 1, is looked at, as the numpy form
    cropped to it. Also, from the same pass: the mask's pixel count, whether it touches the image's border, and its
    bounding box (first row, last row + 1, first column, last column + 1; all 0 for an empty mask)."""
    h, w = mask.shape
    top, bottom, left, right = h, -1, w, -1
    area = 0
    for y in range(h):
        count = 0
        for x in range(w):  # no branch: the compiler vectorises it, and most rows hold none of the part
            count += mask[y, x]
        if count == 0:
            continue
        area += count
        top, bottom = min(top, y), y
        first, last = 0, w - 1
        while not mask[y, first]:
            first += 1
        while not mask[y, last]:
            last -= 1
        left, right = min(left, first), max(right, last)
    if bottom < 0:
        return 0, np.zeros(0, seg.dtype), np.zeros(0), np.zeros(0), 0, False, (0, 0, 0, 0)
    border = top == 0 or left == 0 or bottom == h - 1 or right == w - 1
    m = 2 * ring + 1
    y0, y1 = max(0, top - m), min(h, bottom + m + 1)
    x0, x1 = max(0, left - m), min(w, right + m + 1)
    H, W = y1 - y0, x1 - x0
    # The ring: the crop's mask dilated ``ring`` times by the 4-neighbour cross (branch-free passes), less the mask.
    grown = np.empty((H, W), np.bool_)
    for y in range(H):
        for x in range(W):
            grown[y, x] = mask[y0 + y, x0 + x]
    prev = np.empty_like(grown)
    for _ in range(ring):
        prev[:] = grown
        for y in range(H):
            for x in range(W):
                v = prev[y, x]
                if y > 0:
                    v |= prev[y - 1, x]
                if y < H - 1:
                    v |= prev[y + 1, x]
                if x > 0:
                    v |= prev[y, x - 1]
                if x < W - 1:
                    v |= prev[y, x + 1]
                grown[y, x] = v
    ids = np.empty(H * W, seg.dtype)
    near = np.empty(H * W)
    beside = np.empty(H * W)
    n = k = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mask[y, x] or not grown[y - y0, x - x0]:
                continue
            n += 1
            if not depth[y, x] > 0:
                continue
            best = 0.0
            for yy in range(max(y0, y - ring), min(y1, y + ring + 1)):
                for xx in range(max(x0, x - ring), min(x1, x + ring + 1)):
                    if mask[yy, xx] and depth[yy, xx] > best:
                        best = depth[yy, xx]
            ids[k], near[k], beside[k] = seg[y, x], depth[y, x], best
            k += 1
    return n, ids[:k].copy(), near[:k].copy(), beside[:k].copy(), area, border, (top, bottom + 1, left, right + 1)


def warm() -> None:
    """Load (or, the first time on a machine, compile) every kernel now, with the argument types the fit passes:
    a simulator's start-up pays it (~0.4 s from the cache, ~8 s to compile), not its first rounds."""
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [0.0, 1.0, 0.2], [1.0, 1.0, 0.3], [0.5, 0.5, 1.0]])
    rect_frame(pts, np.array([0.0, 0.0, 1.0]))  # with it, the hull and rectangle pieces it calls
    box_faces(np.eye(3) @ np.ascontiguousarray(pts.T))
    median(np.ones(4))
    quadric_distances(pts, np.eye(3), np.zeros(3), 1.0)
    quadric_gram(pts)
    spans(pts, np.eye(3))
    share_in_box(pts, np.zeros(3), np.eye(3), np.ones(3))
    mask = np.zeros((8, 8), np.bool_)
    mask[3:5, 3:5] = True
    outline_ring(mask, np.ones((8, 8)), np.zeros((8, 8), np.int32), 2)
    mask.flags.writeable = False  # the simulators' per-frame masks are shared read-only: numba types them apart
    outline_ring(mask, np.ones((8, 8)), np.zeros((8, 8), np.int32), 2)
    masked_rays(np.ones((8, 8)), mask, 0, 8, 0, 8, 1.0, 1.0, 4.0, 4.0, np.zeros(3))


__all__ = ["box_faces", "convex_hull", "masked_rays", "median", "min_area_rect_direction", "outline_ring",
           "quadric_distances", "quadric_gram", "rect_frame", "share_in_box", "spans", "warm"]
