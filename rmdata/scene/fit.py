"""The box fit of the axis representation: a part's box from its visible surface points (the pose algebra, with the
paper's rotation formula, is ``rmdata.scene.pose``).

Box fit (``part_from_points``): a camera sees only the faces turned toward it, so the points lie ON some faces of the
part's box. Candidate frames (PCA's axes; PCA's normal with the minimum-area rectangle around the points in its
plane; the gravity-aligned frame: +z and the footprint's minimum-area rectangle) each give the tight box of the
points, and the box whose faces the points lie on (smallest median point-to-face distance) is taken; within
``FACE_TOL`` of the best the gravity-aligned box is preferred (parts rest under gravity), then PCA's. PCA's tilted box
of a cube's top and front faces holds those points inside it, not on its faces: it loses to the true box even when
their volumes are nearly equal. Round parts (a ball, an apple) show the camera about half their surface, so the box of
the points is half as deep: when the points lie on an upright ellipsoid far closer than on any box's faces, the
ellipsoid's box is taken instead (``ELLIPSOID_GAIN``); for an elongated part, when they lie on a circle across its
length (a lying carrot, a can), the box across it is the circle's (``CYLINDER_GAIN``), and a rounded end whose pole
the camera cannot see (the far cap of a capsule seen along its length) is completed from its cap's sphere
(``_cap_end``).

Axis convention, for every box: longitudinal = the axis of the largest extent, normal = the smallest, binormal =
longitudinal x normal, size = (l, w, h) along longitudinal, binormal and normal. Extents within ``TIE_RATIO`` of each
other are tied (their axes are symmetry-equivalent: a cube's faces, a disc's in-plane axes); then the normal is the
most vertical of the tied smallest ones and the longitudinal, among two tied ones, the one nearest to world x — unless
the part's last box (``prior``, see ``rmdata.sim.parts.PartTracker``) shows it did not turn, in which case last
round's choice of axes and signs stays (``follow_prior``), so that the table does not flip between rounds.

Sign convention (deterministic, so that the same cloud always gives the same numbers): the longitudinal axis points
toward the side of its largest absolute world component being positive (e.g. a part lying along y gets +y); the
normal axis gets the same rule, except that a normal that is mostly vertical points up (+z), so the normal of a
table-top slab is [0, 0, 1]; the binormal is then longitudinal x normal, so that (longitudinal, normal, binormal) is a
right-handed frame. Ties (|component| equal within 1e-9) are broken in x, y, z order. A tracked axis whose rule is
nearly undecided (components within ``SIGN_MARGIN``) keeps last round's sign instead.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rmdata.errors import RmdataError
from rmdata.records import Part
from rmdata.scene.pose import cross3

MIN_POINTS = 4
# Eigenvalue ratio above which two PCA axes count as undetermined (a cube's faces give 1.0; a 4:3 box gives 0.56).
ISOTROPIC_RATIO = 0.8
# Extents within this ratio of each other are tied: which of their axes is called longitudinal or normal is a choice
# among symmetry-equivalent axes, not a measurement (a cube's faces read 3.9-4.1 cm from a camera).
TIE_RATIO = 1.15
# Median point-to-face distances (m) within this of each other count as an equally good fit: about the depth
# quantisation of a simulated camera (ManiSkill's depth comes in whole millimetres).
FACE_TOL = 0.0005
# A part whose new axes are each within this angle of a distinct one of its last axes did not turn (a real turn of
# a cube by 45 degrees exceeds it; a re-estimate of a still one differs by a degree or two).
FOLLOW_DEG = 20.0
# Last round's frame stays when its box fits the new points as well and is at most this much larger than the best
# fresh box: for a round footprint (a ball, a standing can) every yaw fits, and a fresh choice would wander.
PRIOR_VOLUME_GAIN = 1.03
# |component| margin within which the sign rule counts as undecided; a tracked axis then keeps its last sign.
SIGN_MARGIN = 0.1
# A round part (a ball, an apple, a spoon's bowl) shows a camera about half its surface: a box around that half is
# half as deep as the part. An upright ellipsoid (vertical axis, any yaw) fit to the points completes it, when the
# points lie on it this many times closer than on the box's faces (measured: balls, apples and a spoon's bowl 0.04-0.1;
# a lying capsule, which is no ellipsoid and must keep its box, 0.33-0.36; boxes above 1).
ELLIPSOID_GAIN = 0.2
ELLIPSOID_MIN_POINTS = 40  # 5 per unknown of the fit: fewer points fit some quadric exactly
# The same for an elongated part with a round cross-section (a lying carrot, a can): a circle fit to the points of
# its middle, across its longest axis (measured: capsules and cans 0.04-0.18; boxes and bars above 0.3).
CYLINDER_GAIN = 0.25
# A rounded end's points lie on its sphere within this share of the radius (a simulated camera's lying carrot: 1-3 %
# of 14 mm, with depth in whole millimetres; a flat end's disc is far off any sphere).
CAP_FIT = 0.05
CAP_MIN_POINTS = 10
CAP_SPAN = 0.3
CAP_VS_SIDE = 0.5
CAP_MIN_BEYOND = 5  # points on the hemisphere itself, beyond its centre
UP = np.array([0.0, 0.0, 1.0])


class DegenerateCloudError(RmdataError, ValueError):
    """A point cloud from which no axes can be derived (too few points, NaN, all on one line)."""


# The sign rules read a 3-vector's components as floats: the same comparisons as on numpy scalars, without numpy's
# per-call set-up (a box fit signs two axes).
_SQRT_HALF = float(np.sqrt(0.5))


def _canonical_sign(v: np.ndarray, prefer_up: bool = False) -> np.ndarray:
    c = v.tolist()
    if prefer_up and abs(c[2]) >= _SQRT_HALF:
        return v if c[2] > 0 else -v
    a = [abs(x) for x in c]
    top = max(a) - 1e-9
    k = next(i for i in range(3) if a[i] >= top)
    return v if c[k] > 0 else -v


def _sign_undecided(v: np.ndarray, prefer_up: bool) -> bool:
    """The sign rule is close to choosing the other way (a tiny turn would flip it)."""
    c = v.tolist()
    if prefer_up:
        if abs(abs(c[2]) - _SQRT_HALF) < SIGN_MARGIN / 2:
            return True
        if abs(c[2]) >= _SQRT_HALF:
            return False
    a = sorted(abs(x) for x in c)
    return a[2] - a[1] < SIGN_MARGIN


def _signed(v: np.ndarray, ref: np.ndarray | None, prefer_up: bool) -> np.ndarray:
    if ref is not None and _sign_undecided(v, prefer_up):
        return v if float(v @ ref) > 0 else -v
    return _canonical_sign(v, prefer_up)


def _median(x: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array: its middle entry, or the mean of the two middle ones, by
    ``np.partition`` (np.median's general set-up costs more than the selection; a fit takes several)."""
    h = len(x) // 2
    if len(x) % 2:
        return float(np.partition(x, h)[h])
    lo, hi = np.partition(x, (h - 1, h))[h - 1:h + 1]
    return float(lo + hi) / 2


def _rect_frame(centered: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Rows: the minimum-area rectangle's long side, its short side (normal x long side), the normal: the rectangle
    OpenCV's ``minAreaRect`` finds (rotating calipers over the hull) around the points projected on the plane
    perpendicular to ``normal`` (unit)."""
    import cv2

    e1 = cross3(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = cross3(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = cross3(normal, e1)
    # In millimetres: OpenCV takes float32 points and its caliper tests use absolute epsilons; at the scale of a
    # part in metres (a few centimetres) they would merge hull vertices that are not the same.
    xy = (centered @ np.stack([e1, e2], axis=1) * 1000.0).astype(np.float32)
    _, (w, h), angle = cv2.minAreaRect(xy)
    if min(w, h) > 1e-6 * max(w, h):
        t = np.radians(angle)
        d = (np.cos(t), np.sin(t)) if w >= h else (-np.sin(t), np.cos(t))  # the angle is the width side's
    else:  # points on one line (OpenCV's angle is unreliable there, its rectangle flat): the line's direction
        d = np.linalg.eigh(xy.T.astype(np.float64) @ xy)[1][:, 1]
    a = d[0] * e1 + d[1] * e2
    a -= normal * float(a @ normal)
    a /= np.linalg.norm(a)
    return np.stack([a, cross3(normal, a), normal])


class _Box:
    """The tight box of a centred cloud in a frame (rows = axes), and how far its points lie from its faces."""

    def __init__(self, rows: np.ndarray, frame: np.ndarray):
        """``rows``: the centred cloud transposed, (3, N) and contiguous (a reduction along rows is ~10 times faster
        than down the columns of (N, 3))."""
        self.frame = frame
        local = frame @ rows
        self.lo, self.hi = local.min(axis=1), local.max(axis=1)
        self.ext = self.hi - self.lo
        # Every point is inside its tight box; on a face when its distance to the nearest face is ~0: along each
        # axis min(p - lo, hi - p) = ext / 2 - |p - mid|.
        mid = ((self.lo + self.hi) / 2)[:, None]
        self.face_dist = _median((self.ext[:, None] / 2 - np.abs(local - mid)).min(axis=0))

    @property
    def volume(self) -> float:
        """The box's volume, each extent at least 1 mm: a flat sheet still compares by its area (asked only where a
        prior box is compared)."""
        return float(np.prod(np.maximum(self.ext, 1e-3)))


def _candidate_frames(centered: np.ndarray, evals: np.ndarray, evecs: np.ndarray) -> list[np.ndarray]:
    """Frames (rows = axes, any order) to fit a box in, in order of preference among equally good fits."""
    scale = float(evals[-1])
    gravity = _rect_frame(centered, UP)
    if evals[1] / scale > ISOTROPIC_RATIO:
        # The two largest eigenvalues are nearly equal (a cube, a square, a disc): PCA's in-plane axes are then
        # arbitrary; keep its normal (gravity's when all three are nearly equal) and take the in-plane axes from
        # the minimum-area rectangle, which follows the faces.
        normal = UP if evals[0] / scale > ISOTROPIC_RATIO else evecs[:, 0]
        return [gravity, _rect_frame(centered, normal)]
    pca = np.stack([evecs[:, 2], cross3(evecs[:, 0], evecs[:, 2]), evecs[:, 0]])
    return [gravity, pca, _rect_frame(centered, evecs[:, 0])]


def _upright_ellipsoid(centered: np.ndarray, box: _Box,
                       within: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """An ellipsoid with a vertical axis fit to the points: (frame rows, centre, extents, median distance of the
    points to its surface), or None when the points do not describe one (a flat face, a box's corner).

    Algebraic fit a x² + b y² + c xy + d z² + e x + f y + g z + h = 0 (the null vector of the design matrix), its
    distances first-order (Sampson). The in-plane axes are the quadric's, or the box's where it is round in plane
    (a ball: every yaw fits; the box's frame is the one the tracker keeps). ``within``: the caller's bound on that
    distance; an ellipsoid no closer is None at once (a distance is >= 0: a bound of 0 rules out every one)."""
    if not within > 0:
        return None

    s = float(box.ext.max())
    u = centered / s  # unit scale: a conditioned design matrix
    M = np.empty((8, len(u)))  # the design matrix's columns as rows: [x², y², xy, z², x, y, z, 1]
    M[4:7] = u.T
    M[0], M[1], M[2], M[3], M[7] = M[4] * M[4], M[5] * M[5], M[4] * M[5], M[6] * M[6], 1.0
    theta = np.linalg.eigh(M @ M.T)[1][:, 0]  # the null vector (least squares): 8x8, not an SVD of N x 8
    A = np.array([[theta[0], theta[2] / 2, 0.0], [theta[2] / 2, theta[1], 0.0], [0.0, 0.0, theta[3]]])
    if theta[3] < 0:
        A, theta = -A, -theta
    plane, vec = np.linalg.eigh(A[:2, :2])  # the horizontal block alone: a ball's equal eigenvalues stay apart
    if min(plane.min(), theta[3]) <= 1e-9 * max(plane.max(), theta[3]):
        return None  # not an ellipsoid (a hyperboloid, a cylinder, a plane)
    c0 = -0.5 * np.linalg.solve(A, theta[4:7])
    K = float(c0 @ A @ c0 - theta[7])
    if K <= 0:
        return None
    d = u - c0
    g = d @ A  # half the quadric's gradient at each point
    dist = _median(np.abs((g * d).sum(axis=1) - K) / np.maximum(2 * np.linalg.norm(g, axis=1), 1e-12)) * s
    if not dist < within:
        return None  # the caller takes an ellipsoid only this close: its box and checks need not be worked out
    vertical = bool(abs(box.frame[:, 2]).max() > 1 - 1e-9)
    if vertical and plane.max() <= TIE_RATIO ** 2 * plane.min():
        frame = box.frame.copy()
    else:
        frame = np.array([[vec[0, 0], vec[1, 0], 0.0], [vec[0, 1], vec[1, 1], 0.0], [0.0, 0.0, 1.0]])
    ext = 2 * s * np.sqrt(K / np.einsum("ij,jk,ik->i", frame, A, frame))
    seen = np.ptp(centered @ frame.T, axis=0)
    # A camera sees at least about half of a round part: a completion that more than doubles what is seen, or that
    # does not hold what is seen, is not this part's.
    if np.any(ext < seen - 0.002) or np.any(ext > 2.2 * seen + 0.002):
        return None
    return frame, c0 * s, ext, dist


def _round_section(centered: np.ndarray, box: _Box) -> tuple[np.ndarray, np.ndarray, float, float] | None:
    """A circle across the box's longest axis fit to the points of the middle 60 % of its length (the ends may be
    caps): (centre offset in the box frame, extents, median distance to the circle, median distance to the box's
    four side faces), or None when the box is not elongated, the circle cannot be the part's, or the points lie on
    the box's side faces as close as ``CYLINDER_GAIN`` allows (a box's section: its rounded ends are then never
    searched for, the costly part of the fit)."""
    k = int(np.argmax(box.ext))
    o = [j for j in range(3) if j != k]
    if box.ext[k] <= TIE_RATIO * box.ext[o].max():
        return None
    local = centered @ box.frame.T
    mid = local[np.abs(local[:, k] - (box.lo[k] + box.hi[k]) / 2) < 0.3 * box.ext[k]]
    if len(mid) < ELLIPSOID_MIN_POINTS:
        return None
    a, b = mid[:, o[0]], mid[:, o[1]]
    D, E, F = np.linalg.lstsq(np.stack([a, b, np.ones_like(a)], 1), -(a * a + b * b), rcond=None)[0]
    ca, cb = -D / 2, -E / 2
    r = float(np.sqrt(max(ca * ca + cb * cb - F, 0.0)))
    seen = box.ext[o].max()
    # Seen from any side, a round section shows at least 1/sqrt(2) of its diameter along one of the box's axes.
    if not seen - 0.002 <= 2 * r <= np.sqrt(2) * seen + 0.002:
        return None
    dist = _median(np.abs(np.hypot(a - ca, b - cb) - r))
    lo, hi = box.lo[o], box.hi[o]
    side = _median(np.minimum.reduce([a - lo[0], hi[0] - a, b - lo[1], hi[1] - b]))
    if not dist < CYLINDER_GAIN * side:
        return None
    rho = np.hypot(local[:, o[0]] - ca, local[:, o[1]] - cb)
    lo_k, hi_k = box.lo[k], box.hi[k]
    for sgn in (-1.0, 1.0):
        end = _cap_end(local[:, k], rho, r, sgn, hi_k if sgn > 0 else lo_k, box.ext[k])
        if end is not None:
            hi_k, lo_k = (end, lo_k) if sgn > 0 else (hi_k, end)
    offset, ext = (box.lo + box.hi) / 2, box.ext.copy()
    offset[o], ext[o] = (ca, cb), 2 * r
    offset[k], ext[k] = (lo_k + hi_k) / 2, hi_k - lo_k
    return offset, ext, dist, side


def _row_medians(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row, ``np.median(values[i, mask[i]])`` (rows with at least one True), for all rows at once: the masked-out
    entries sort last, and the median is the mean of the middle one or two of each row's count."""
    v = np.sort(np.where(mask, values, np.inf), axis=1)
    m = mask.sum(axis=1)
    rows = np.arange(len(v))
    return (v[rows, (m - 1) // 2] + v[rows, m // 2]) / 2


def _subset_medians(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``_row_medians`` of one vector (N,) under each row of ``mask`` (R, N), without an (R, N) sort: the vector is
    sorted once, and each row's middle entries are found by counting its members in that order. The same entries,
    so the same numbers."""
    order = np.argsort(values, kind="stable")
    count = np.cumsum(mask[:, order], axis=1)
    m = count[:, -1]
    lo = (count > ((m - 1) // 2)[:, None]).argmax(axis=1)
    hi = (count > (m // 2)[:, None]).argmax(axis=1)
    ranked = values[order]
    return (ranked[lo] + ranked[hi]) / 2


def _cap_end(s: np.ndarray, rho: np.ndarray, r: float, sgn: float, seen: float, length: float) -> float | None:
    """Where a rounded end (a capsule's hemispherical cap of radius ``r``) really ends, when the camera cannot see its
    pole: looking along a lying capsule, the far cap shows only its top, up to the silhouette, and the seen length
    falls short by up to a radius. ``s``, ``rho``: the points' coordinate along the axis and distance from it;
    ``sgn``, which end; ``seen``, the last seen coordinate there. The cap's centre (on the axis, one radius inside
    the end) is the one on whose sphere the end's points lie (median distance, a 1-D search); None for an end that is
    no such cap (a can's flat end, a box's corner) or whose pole shows already."""
    cap = sgn * (s - (seen - sgn * length / 2)) > 0.3 * length  # the last 20 % of the length
    if cap.sum() < CAP_MIN_POINTS:
        return None
    grid = seen - sgn * r + sgn * np.linspace(-0.3 * r, 0.9 * r, 121)
    # Only points beyond some candidate centre take part in any median: the others (the middle of a long part's
    # last 20 %) are left out before the (candidates x points) arrays are built.
    cap &= sgn * (s - grid[0]) > 0
    sc, rc = s[cap], rho[cap]
    d = sgn * (sc[None, :] - grid[:, None])  # axial distance beyond each candidate centre
    beyond = d > 0  # on the hemisphere, not the side, if this were the centre
    cost = np.full(len(grid), np.inf)
    # A candidate needs points well over its cap (near the centre, the sphere and the side are one surface: a can's
    # side would pass), and they must lie on the sphere clearly better than on the side continued.
    ok = ((d > CAP_SPAN * r) & beyond).sum(axis=1) >= CAP_MIN_BEYOND
    if ok.any():
        d, beyond = d[ok], beyond[ok]
        sphere = _row_medians(np.abs(np.sqrt(d * d + (rc * rc)[None, :]) - r), beyond)
        sides = _subset_medians(np.abs(rc - r), beyond)
        cost[ok] = np.where(sphere < CAP_VS_SIDE * sides, sphere, np.inf)
    i = int(np.argmin(cost))
    if not cost[i] < CAP_FIT * r:
        return None
    end = float(grid[i] + sgn * r)
    return end if sgn * (end - seen) > 0 else None


_FOLLOW_COS = float(np.cos(np.radians(FOLLOW_DEG)))


def _matching(frame: np.ndarray, prior: Part) -> list[int] | None:
    """Which axis of ``frame`` (rows) each of the prior's (longitudinal, binormal, normal) is, if every one is within
    FOLLOW_DEG of a distinct one; None when the part turned (or the frames do not correspond)."""
    P = np.stack([prior.longitudinal, prior.binormal, prior.normal])
    C = np.abs(frame @ P.T)  # C[i, j] = |cos(axis i, prior axis j)|
    order = C.argmax(axis=0).tolist()
    if len(set(order)) < 3 or float(C[order, [0, 1, 2]].min()) < _FOLLOW_COS:
        return None
    return order


def _holds_convention(size: np.ndarray) -> bool:
    """l is the largest extent and h the smallest, up to ties (TIE_RATIO)."""
    l, w, h = size
    return bool(TIE_RATIO * l >= max(w, h) and h <= TIE_RATIO * min(l, w))


def _fixed_order(frame: np.ndarray, ext: np.ndarray) -> list[int]:
    """(longitudinal, binormal, normal) indices by extent; among tied extents, the normal is the most vertical and
    the longitudinal the one nearest to world x (then y), so that a cube resting on the table gets normal = up."""
    low = [k for k in range(3) if ext[k] <= TIE_RATIO * ext.min() + 1e-12]
    n = min(low, key=lambda k: (-round(abs(frame[k, 2]), 9), ext[k], k))
    a, b = (k for k in range(3) if k != n)
    if max(ext[a], ext[b]) <= TIE_RATIO * min(ext[a], ext[b]):
        lon = min((a, b), key=lambda k: (-round(abs(frame[k, 0]), 9), -round(abs(frame[k, 1]), 9), k))
    else:
        lon = a if ext[a] > ext[b] else b
    return [lon, a + b - lon, n]


def _label(frame: np.ndarray, ext: np.ndarray, prior: Part | None) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                            np.ndarray]:
    """(longitudinal, binormal, normal, size) of a box: last round's labelling and signs where the part did not turn
    and they still hold the convention up to ties, else the fixed rule and the sign rule."""
    order = _matching(frame, prior) if prior is not None else None
    if order is not None and not _holds_convention(ext[order]):
        order = None
    if order is None:
        order, ref_l, ref_n = _fixed_order(frame, ext), None, None
    else:
        ref_l, ref_n = prior.longitudinal, prior.normal
    lon = _signed(frame[order[0]], ref_l, prefer_up=False)
    nor = _signed(frame[order[2]], ref_n, prefer_up=True)
    nor = nor - lon * float(nor @ lon)  # exact orthogonality against rounding
    nor /= np.linalg.norm(nor)
    return lon, cross3(lon, nor), nor, ext[order]


def part_from_points(name: str, points: np.ndarray, *, source: str = "points", prior: Part | None = None) -> Part:
    """The box of an (N, 3) cloud of a part's visible surface as a Part: center, (l, w, h) extents and the three
    unit axes (see the module docstring for the fit and the conventions).

    ``center`` is the centre of the box (not the mean, which is biased toward dense faces). ``prior``, the part's box
    of the last round (same part, same camera): when the part did not turn, its choice among symmetry-equivalent
    axes and signs is kept, and so is its frame itself when that fits the new points as well (a round footprint).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DegenerateCloudError(f"part {name!r}: expected an (N, 3) point cloud, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise DegenerateCloudError(f"part {name!r}: the point cloud holds NaN or infinite values")
    if len(pts) < MIN_POINTS:
        raise DegenerateCloudError(f"part {name!r}: {len(pts)} points, at least {MIN_POINTS} are needed")
    mean = pts.mean(axis=0)
    centered = pts - mean
    cov = centered.T @ centered / len(pts)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    scale = max(float(evals[-1]), 1e-300)
    if evals[-1] <= 1e-14 or evals[1] / scale < 1e-10:
        raise DegenerateCloudError(
            f"part {name!r}: the points are {'all the same' if evals[-1] <= 1e-14 else 'collinear'}; "
            "no plane, so no normal axis")
    rows = np.ascontiguousarray(centered.T)
    boxes = [_Box(rows, f) for f in _candidate_frames(centered, evals, evecs)]
    best_dist = min(b.face_dist for b in boxes)
    box = next(b for b in boxes if b.face_dist <= best_dist + FACE_TOL)
    if prior is not None:
        kept = _Box(rows, np.stack([prior.longitudinal, prior.binormal, prior.normal]))
        if kept.face_dist <= box.face_dist + FACE_TOL and kept.volume <= PRIOR_VOLUME_GAIN * box.volume:
            box = kept
    frame, center, ext = box.frame, mean + box.frame.T @ ((box.lo + box.hi) / 2), box.ext
    limit = ELLIPSOID_GAIN * box.face_dist
    round_fit = _upright_ellipsoid(centered, box, limit) if len(pts) >= ELLIPSOID_MIN_POINTS else None
    if round_fit is not None and round_fit[3] < limit:
        frame, center, ext = round_fit[0], mean + round_fit[1], round_fit[2]
    elif (section := _round_section(centered, box)) is not None:  # it holds only a circle closer than the faces
        center, ext = mean + box.frame.T @ section[0], section[1]
    lon, bin_, nor, size = _label(frame, ext, prior)
    return Part(name=name, center=center, size=size, longitudinal=lon, normal=nor, binormal=bin_,
                n_points=len(pts), source=source)


def follow_prior(prior: Part, part: Part) -> Part:
    """``part`` (any box: an exact one standing in for a hidden part) labelled as ``prior`` was, where it did not
    turn: the same axes, permuted and signed as last round's, so that the table does not flip with its source."""
    frame = np.stack([part.longitudinal, part.binormal, part.normal])
    lon, bin_, nor, size = _label(frame, np.asarray(part.size, dtype=np.float64), prior)
    return replace(part, size=size, longitudinal=lon, normal=nor, binormal=bin_)


def share_inside(points: np.ndarray, part: Part, margin: float) -> float:
    """Share of the points within ``margin`` (m) of the inside of the part's box."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(pts):
        return 0.0
    local = (pts - part.center) @ np.stack([part.longitudinal, part.binormal, part.normal]).T
    return float(np.mean(np.all(np.abs(local) <= np.asarray(part.size) / 2 + margin, axis=1)))


def part_from_box(name: str, points: np.ndarray, R: np.ndarray, source: str = "mesh") -> Part:
    """A Part from exact geometry: the box of ``points`` (world) in the frame ``R`` (columns: the object's axes), its
    axes ordered by extent. Ties (within 0.1 mm) keep x, y, z order for the longitudinal axis and prefer the most
    vertical axis as the normal, so that a cube or a ball resting on the table gets normal = up."""
    local = np.asarray(points, dtype=np.float64) @ R
    lo, hi = local.min(axis=0), local.max(axis=0)
    ext = hi - lo
    li = sorted(range(3), key=lambda k: (-round(ext[k], 4), k))[0]
    rest = [k for k in range(3) if k != li]
    ni = min(rest, key=lambda k: (round(ext[k], 4), -abs(R[2, k])))
    bi = next(k for k in rest if k != ni)
    lon = _canonical_sign(R[:, li])
    nor = _canonical_sign(R[:, ni], prefer_up=True)
    return Part(name, R @ ((lo + hi) / 2), [ext[li], ext[bi], ext[ni]], lon, nor, cross3(lon, nor),
                n_points=len(local), source=source)
