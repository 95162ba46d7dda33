"""RGB-D frame → scene information: what a real camera gives in place of a simulator's observation and ``scene``.

A frame (``RgbdFrame``: RGB, depth in metres, intrinsics K, world-to-camera extrinsic) and one boolean mask per named
part (from the support-query segmenter, or any other) give the scene table the model reads. Per part, as the
simulator adapters do (``rmdata.sim.simulator.deproject``, then the box fit ``rmdata.scene.fit.part_from_points``,
through a ``rmdata.sim.parts.PartTracker`` when one is given, so that axes do not flip between frames), after cleaning
the pixels a real camera gets wrong and a simulator does not (``Cleaning``, defaults for an Intel RealSense D435i):

1. **Erosion** by ``erode_px`` pixels: a mask's edge pixels mix foreground and background, in the mask (a
   segmenter's outline is a pixel or two off) and in the depth (stereo matching and the depth-to-colour alignment
   smear depth edges; "flying pixels" between the part and what is behind it). The 4-neighbour cross, iterated: each
   pass moves the edge in by 0.7-1 px by its direction, enough to take every pixel that straddles it (a square would
   take up to 1.4 px off a diagonal edge). A thin mask is eroded less (down to none), and the note says by how
   much: erosion leaves at least ``erode_keep`` of the mask's pixels and ``min_points`` points. A thin part is all
   edge (a hoop's ring or a goal net's wires, 2-3 px wide at 256 px): eroded by 2 px, what is left is a few
   fragments whose box is not the part's (measured on held-out validation scenes, seeds 20000+, true masks against the
   meshes' exact boxes: centre 1.4 -> 0.9 cm, longitudinal axis 6.4 -> 3.6 degrees, and no part left without a
   row). The image border is not a mask edge.
2. **Holes and range**: depth 0, NaN, inf or negative is no return; a depth nearer than ``near`` or farther than
   ``far`` is outside what the camera measures reliably (D435i: minimum distance 0.1-0.3 m depending on resolution;
   beyond about 3 m its error, growing with the square of the distance, is centimetres).
3. **Depth band** (global): a pixel farther from the part's median depth than
   ``max(band_k * 1.4826 * MAD, band_share * seen width, band_min)`` is not on the part (background seen past a loose
   mask, a surface behind a hole, depth spikes). The median and the MAD (median absolute deviation; 1.4826 * MAD
   estimates the standard deviation of normally spread values) are not pulled by the outliers themselves, as a mean
   and a standard deviation are; ``band_k`` = 3.5 is Iglewicz and Hoaglin's usual cut. The width term keeps a part's
   real depth spread: a compact part is about as deep as the camera sees it wide, so a handle standing 3 cm out of a
   40 cm front stays; and a part seen along its length (a rod toward the camera) spreads its depths evenly, whose MAD
   band covers them all (an even spread's 3.5 * 1.4826 * MAD is 1.3 times its whole range).
4. **Seen through** (local): a pixel more than ``max(behind_tol, behind_rel * depth)`` behind a kept pixel of the
   same mask within ``behind_px`` pixels is not the part's surface but what lies behind it, seen through a gap the
   mask covers: a goal net's or a basket's holes, a ring's or a handle's inside, the gaps between a fork's tines,
   the background beside a part's outline. A segmenter's mask is filled where the part's own pixels are wires a
   pixel wide, and the band cannot take such pixels when the part is deep (a goal's band is +-10 cm). A surface at
   a grazing angle steps less than that between pixels (at 1 m and f = 600 px, 6 mm per pixel at 75 degrees), so the
   part's own slopes stay. Measured on the simulators' held-out scenes (predicted masks' boxes against the true
   masks'): the centre error 1.12 -> 0.76 cm, the goal's 6.3 -> 1.2 cm; the true masks' boxes against the exact ones
   unchanged (0.89 cm).
5. **Neighbour support** (local): a pixel is kept when at least ``min_support`` of its 8 neighbours (kept so far)
   have a depth within ``max(support_tol, support_rel * depth)`` of its own: a point of a surface has surface points
   beside it, a speckle or spike has none. This catches what the band cannot: a spike inside the band, which would
   still stretch the tight box the fit takes (its extents are the points' extremes). The tolerance allows for the
   camera's noise and for a surface at a grazing angle (at 1 m and f = 600 px, a face at 75 degrees steps 6 mm per
   pixel). A pixel-space rule rather than a 3-D radius or k-nearest-neighbour one (Open3D's radius and statistical
   outlier removal): the pixel grid is the camera's own neighbourhood, and a radius in metres would have to follow
   the point spacing, which grows with the distance and with the angle of the surface.

A part keeps its row when at least ``min_points`` points are left (the adapters' minimum); otherwise, or when the fit
finds the cloud degenerate, it gets no row, and its ``PartNote`` says why: no part is dropped silently. A part whose
mask touches the image border, or whose outline another given part covers in front of it, is "points-occluded", as
in the adapters (``rmdata.sim.view``); and ``SceneInfo.seen`` gets the adapters' view notes for the given masks.

What cleaning does not do: background pixels wider than ``erode_px`` at a depth inside the band (a mask 3 px too big
around a cube on a table, whose table pixels beside the cube are at the cube's own depth) stay; raise ``erode_px``
for loose masks. Lens distortion is not modelled (the pinhole model of ``deproject``): give rectified images.

A real robot knows its gripper from its own state: pass it as ``gripper``. Without it the table gets
``NEUTRAL_GRIPPER`` and the result says so (``gripper_assumed``): the model will read a gripper that is not there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from rmdata.dialogue.representation import get_representation
from rmdata.errors import ConfigError
from rmdata.records import SCHEMA_VERSION, GripperPose, Part, SceneInfo
from rmdata.scene.fit import DegenerateCloudError, part_from_points
from rmdata.segment.images import as_binary_mask, rgb_problems
from rmdata.sim.parts import POINTS, POINTS_OCCLUDED, PartTracker
from rmdata.sim.simulator import Observation, deproject
from rmdata.sim.view import Outline, is_occluded, view_notes

IDENTITY_EXTRINSIC = np.hstack([np.eye(3), np.zeros((3, 1))])
# A rotation read from a file is rounded (calibration tools print 4-6 decimals): R^T R may differ from I by ~1e-4.
ORTHO_TOLERANCE = 1e-3
# The stand-in gripper when the robot's own pose is not given: open, pointing down, fingers opening along y, at the
# world origin. Flagged in the result: it is a placeholder, not a measurement.
NEUTRAL_GRIPPER = GripperPose([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], closed=False)
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)
_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


@dataclass(frozen=True)
class Cleaning:
    """How a part's pixels are cleaned before the box fit (see the module docstring for each rule and its reason).

    erode_px: pixels eroded from the mask's edge (mixed foreground/background pixels); less where the mask is thin.
    erode_keep: the share of the mask's pixels erosion must leave (0.5: a mask thinner than about 4 erosions wide
        is eroded less).
    near, far: depths (m) outside which a return is not trusted (RealSense D435i: 0.1 m and 3 m).
    band_k: MAD multiples of the depth band around the part's median depth (3.5, Iglewicz and Hoaglin's cut).
    band_share: the band is at least this share of the part's seen width (a compact part is about as deep as wide).
    band_min: the band's floor (m), for flat parts seen head on, whose MAD is only the camera's noise.
    behind_px, behind_tol, behind_rel: a pixel more than max(behind_tol, behind_rel * depth) (m) behind a kept pixel
        of the mask at most behind_px pixels away is seen through the part (rule 4).
    support_tol, support_rel: a neighbour supports a pixel when its depth is within max(support_tol, support_rel *
        depth) of the pixel's (m; noise and grazing surfaces).
    min_support: supporting neighbours (of 8) a pixel needs (2: isolated spikes and pairs of spikes go, a line one
        pixel wide stays).
    min_points: points a part needs after cleaning for a row (the simulator adapters' MIN_VISIBLE_POINTS).
    """

    erode_px: int = 2
    erode_keep: float = 0.5
    near: float = 0.1
    far: float = 3.0
    band_k: float = 3.5
    band_share: float = 0.5
    band_min: float = 0.01
    behind_px: int = 2
    behind_tol: float = 0.03
    behind_rel: float = 0.05
    support_tol: float = 0.005
    support_rel: float = 0.01
    min_support: int = 2
    min_points: int = 20

    def problems(self) -> list[str]:
        out = []
        if self.erode_px < 0:
            out.append(f"erode_px is {self.erode_px}; it must be 0 or more")
        if not 0 <= self.erode_keep <= 1:
            out.append(f"erode_keep is {self.erode_keep}; it is a share of the mask, from 0 to 1")
        if not 0 <= self.near < self.far:
            out.append(f"the depth range [{self.near}, {self.far}] m is empty or negative")
        if self.behind_px < 0:
            out.append(f"behind_px is {self.behind_px}; it must be 0 (no seen-through rule) or more")
        for name in ("band_k", "band_share", "band_min", "behind_tol", "behind_rel", "support_tol", "support_rel"):
            if not getattr(self, name) >= 0:
                out.append(f"{name} is {getattr(self, name)}; it must be 0 or more")
        if not 0 <= self.min_support <= 8:
            out.append(f"min_support is {self.min_support}; a pixel has 8 neighbours")
        if self.min_points < 4:
            out.append(f"min_points is {self.min_points}; the box fit needs at least 4 points")
        return out


def rigid_problems(T: np.ndarray, what: str) -> list[str]:
    """What keeps ``T`` (3x4 or 4x4) from being a rigid transform: a rotation (orthonormal within
    ``ORTHO_TOLERANCE``, determinant +1) and a translation, with a 4x4's last row (0, 0, 0, 1)."""
    T = np.asarray(T)
    if T.shape not in ((3, 4), (4, 4)):
        return [f"{what} has shape {T.shape}; a transform is 4x4 (or 3x4 without its last row)"]
    if not np.issubdtype(T.dtype, np.number) or not np.isfinite(T).all():
        return [f"{what} holds values that are not finite numbers"]
    problems = []
    if T.shape == (4, 4) and not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        problems.append(f"{what}'s last row is {T[3].tolist()}, a rigid transform's is [0, 0, 0, 1]")
    R = T[:3, :3].astype(np.float64)
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ORTHO_TOLERANCE:
        problems.append(f"{what}'s rotation is not orthonormal (R^T R differs from I by {err:.2g}): no rigid "
                        "transform (scaled, sheared, or not a rotation at all)")
    elif np.linalg.det(R) < 0:
        problems.append(f"{what}'s rotation has determinant -1: a reflection (a left-handed frame, or one axis "
                        "flipped), not a rotation")
    return problems


def as_world_to_camera(T: np.ndarray) -> np.ndarray:
    """A checked rigid transform (``rigid_problems`` empty) as the 3x4 the code uses, its rotation made exactly
    orthonormal (the nearest rotation, by SVD), so that a file's rounding does not leak into every point."""
    T = np.asarray(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    return np.hstack([U @ Vt, T[:3, 3:4]])


def intrinsic_problems(K: np.ndarray, what: str = "K") -> list[str]:
    """What keeps ``K`` from being a pinhole camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0."""
    K = np.asarray(K)
    if K.shape != (3, 3):
        return [f"{what} has shape {K.shape}; a camera matrix is 3x3"]
    if not np.issubdtype(K.dtype, np.number) or not np.isfinite(K).all():
        return [f"{what} holds values that are not finite numbers"]
    problems = []
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        problems.append(f"{what}'s focal lengths fx = {K[0, 0]}, fy = {K[1, 1]}: both must be positive "
                        "(an all-zero K is an uncalibrated camera)")
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(K[1, 0]) > 1e-9:
        problems.append(f"{what} is not of the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: last row {K[2].tolist()}")
    elif abs(K[0, 1]) > 1e-9 * max(abs(K[0, 0]), 1.0):
        problems.append(f"{what} has a skew of {K[0, 1]}; the pinhole model used here has none")
    return problems


@dataclass(frozen=True)
class RgbdFrame:
    """One RGB-D camera frame: ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float metres, aligned to the colour image,
    0 or NaN where the camera got no return; ``intrinsic`` K (3x3) of the colour camera; ``extrinsic`` (3x4)
    world-to-camera in the OpenCV convention (x right, y down, z forward), as ``rmdata.sim.simulator.Observation``.
    Without an extrinsic the world is the camera frame (``world_is_camera``): then "up" is -y, not +z, which the
    table's conventions (normal up, gravity-aligned boxes) assume. ``stamp_ns``, the capture time when known;
    ``notes``, how the frame was put together (a bag's time offsets, an ignored distortion). Checked on creation:
    ConfigError lists every problem."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsic: np.ndarray
    extrinsic: np.ndarray = field(default_factory=IDENTITY_EXTRINSIC.copy)
    camera: str = "camera"
    stamp_ns: int | None = None
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        problems = rgb_problems(self.rgb)
        depth = np.asarray(self.depth)
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
            problems.append(f"depth has shape {depth.shape} and type {depth.dtype}; depth is (H, W) float metres "
                            "(the loaders in rmdata.segment.rgbd_io convert millimetres)")
        elif not problems and depth.shape != self.rgb.shape[:2]:
            problems.append(f"depth is {depth.shape[1]}x{depth.shape[0]}, the RGB image {self.rgb.shape[1]}x"
                            f"{self.rgb.shape[0]}; give depth aligned to the colour camera")
        problems += intrinsic_problems(self.intrinsic, "the intrinsic K")
        ext = np.asarray(self.extrinsic)
        problems += (rigid_problems(ext, "the extrinsic") if ext.shape == (3, 4)
                     else [f"the extrinsic has shape {ext.shape}; it is the 3x4 world-to-camera [R | t]"])
        if problems:
            raise ConfigError("not a usable RGB-D frame: " + "; ".join(problems))
        object.__setattr__(self, "depth", depth.astype(np.float64, copy=False))
        object.__setattr__(self, "intrinsic", np.asarray(self.intrinsic, dtype=np.float64))
        object.__setattr__(self, "extrinsic", as_world_to_camera(ext))
        object.__setattr__(self, "notes", tuple(self.notes))

    @property
    def world_is_camera(self) -> bool:
        return bool(np.allclose(self.extrinsic, IDENTITY_EXTRINSIC, atol=1e-12))


def frame_from_observation(obs: Observation) -> RgbdFrame:
    """A simulator's frame as an RgbdFrame: the same scene through the real camera's path (for measuring it)."""
    return RgbdFrame(obs.rgb, obs.depth, obs.intrinsic, obs.extrinsic, obs.camera)


@dataclass(frozen=True)
class PartNote:
    """What happened to one part's pixels, in the order of the cleaning steps (counts of pixels; each step counts
    only what the steps before it left). ``error`` says why the part got no row (None when it got one, with
    ``source`` its Part.source)."""

    name: str
    pixels: int  # in the given mask
    eroded_px: int  # the erosion applied (less than asked where the mask is thin)
    after_erosion: int
    holes: int  # no depth return (0, NaN, inf, negative)
    out_of_range: int  # nearer than ``near`` or farther than ``far``
    depth_outliers: int  # outside the part's depth band
    behind: int  # behind the part's own surface nearby: seen through it
    spikes: int  # without enough supporting neighbours
    points: int  # what the box was fit to
    source: str | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_dict(self) -> dict:
        return {"name": self.name, "ok": self.ok, "pixels": self.pixels, "eroded_px": self.eroded_px,
                "after_erosion": self.after_erosion, "holes": self.holes, "out_of_range": self.out_of_range,
                "depth_outliers": self.depth_outliers, "behind": self.behind, "spikes": self.spikes,
                "points": self.points, "source": self.source, "error": self.error}


@dataclass(frozen=True)
class SceneResult:
    """The scene table of the parts that worked (``scene``), one ``PartNote`` per given mask (in order, failed ones
    included), whether the gripper row is the ``NEUTRAL_GRIPPER`` stand-in, and notes on the frame as a whole."""

    scene: SceneInfo
    parts: tuple[PartNote, ...]
    gripper_assumed: bool
    camera: str = "camera"
    stamp_ns: int | None = None
    notes: tuple[str, ...] = ()

    @property
    def failed(self) -> tuple[PartNote, ...]:
        return tuple(n for n in self.parts if not n.ok)

    def to_dict(self) -> dict:
        """JSON-ready: the scene (``SceneInfo.to_dict``, which ``SceneInfo.from_dict`` reads back) plus the notes."""
        return {"schema_version": SCHEMA_VERSION, "kind": "rmdata.rgbd_scene", "camera": self.camera,
                "stamp_ns": self.stamp_ns, "scene": self.scene.to_dict(), "gripper_assumed": self.gripper_assumed,
                "parts": [n.to_dict() for n in self.parts], "notes": list(self.notes)}


def scene_text(result: SceneResult, instruction: str | None = None, representation: str = "axis") -> str:
    """The text the collector builds from this scene: the round-1 user turn (base prompt, scene table, image marker,
    task) for an ``instruction``, else the scene table alone; in the ``axis`` (the paper's) or ``euler``
    representation (``rmdata.dialogue.representation``)."""
    rep = get_representation(representation)
    return rep.render_scene(result.scene) if instruction is None else rep.first_prompt(result.scene, instruction)


# ------------------------------------------------------------------------------------------------ cleaning
def _crop(mask: np.ndarray) -> tuple[slice, slice]:
    """The mask's bounding box grown by one pixel (inside the image): its neighbourhood, for per-part work on a few
    hundred pixels rather than the whole image; the pixel of margin is what erosion and neighbour support look at."""
    ys, xs = np.nonzero(mask)
    return (slice(max(0, ys.min() - 1), min(mask.shape[0], ys.max() + 2)),
            slice(max(0, xs.min() - 1), min(mask.shape[1], xs.max() + 2)))


def _erode(mask: np.ndarray, px: int, least: float) -> tuple[np.ndarray, int]:
    """``mask`` eroded by up to ``px`` pixels, as far as it keeps at least ``least`` pixels, and by how much."""
    from scipy.ndimage import binary_erosion

    # border_value=1: the image border cuts a part, it is no edge of the mask with mixed pixels.
    for k in range(px, 0, -1):
        eroded = binary_erosion(mask, structure=_CROSS, iterations=k, border_value=1)
        if int(eroded.sum()) >= least:
            return eroded, k
    return mask, 0


def _band(depth: np.ndarray, keep: np.ndarray, fx: float, fy: float, c: Cleaning) -> np.ndarray:
    """The kept pixels within the part's depth band (module docstring, rule 3)."""
    v, u = np.nonzero(keep)
    z = depth[v, u]
    med = float(np.median(z))
    mad = float(np.median(np.abs(z - med)))
    width = max((np.ptp(u) + 1) / fx, (np.ptp(v) + 1) / fy) * med  # metres the mask spans at the median depth
    band = max(c.band_k * 1.4826 * mad, c.band_share * width, c.band_min)
    out = keep.copy()
    out[v, u] = np.abs(z - med) <= band
    return out


def _in_front(depth: np.ndarray, keep: np.ndarray, c: Cleaning) -> np.ndarray:
    """The kept pixels not seen through the part: none of the kept pixels within ``behind_px`` is more than the
    tolerance nearer (rule 4)."""
    from scipy.ndimage import minimum_filter

    if c.behind_px == 0:
        return keep
    z = np.where(keep, depth, np.inf)
    nearest = minimum_filter(z, size=2 * c.behind_px + 1, mode="constant", cval=np.inf)
    with np.errstate(invalid="ignore"):  # inf - inf off the mask: NaN, compares False
        behind = z - nearest > np.maximum(c.behind_tol, c.behind_rel * z)
    return keep & ~behind


def _supported(depth: np.ndarray, keep: np.ndarray, c: Cleaning) -> np.ndarray:
    """The kept pixels with at least ``min_support`` neighbours (kept) at a depth close to theirs (rule 5)."""
    z = np.pad(np.where(keep, depth, np.nan), 1, constant_values=np.nan)
    h, w = keep.shape
    centre = z[1:-1, 1:-1]
    tol = np.maximum(c.support_tol, c.support_rel * centre)
    count = np.zeros(keep.shape, dtype=np.int8)
    for dy, dx in _NEIGHBOURS:
        nb = z[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        count += np.abs(nb - centre) <= tol  # NaN (not kept, or outside) compares False
    return keep & (count >= c.min_support)


def clean_mask(depth: np.ndarray, mask: np.ndarray, intrinsic: np.ndarray, c: Cleaning,
               name: str = "part") -> tuple[np.ndarray, PartNote]:
    """The pixels of ``mask`` (H, W bool) whose depth the box fit can trust, as an (H, W) mask, and the note of what
    each rule took (``error`` set when fewer than ``min_points`` are left). ``depth`` in metres, NaN/0 = no return."""
    note = dict(name=name, pixels=int(mask.sum()), eroded_px=0, after_erosion=0, holes=0, out_of_range=0,
                depth_outliers=0, behind=0, spikes=0, points=0)
    keep_full = np.zeros(mask.shape, dtype=bool)
    if note["pixels"] == 0:
        return keep_full, PartNote(**note, error="the mask is empty: the segmenter found no pixel of the part")
    ys, xs = _crop(mask)
    m, d = mask[ys, xs], depth[ys, xs]
    keep, note["eroded_px"] = _erode(m, c.erode_px, max(c.min_points, c.erode_keep * note["pixels"]))
    note["after_erosion"] = n = int(keep.sum())
    with np.errstate(invalid="ignore"):
        returned = np.isfinite(d) & (d > 0)
        keep &= returned
        note["holes"], n = n - int(keep.sum()), int(keep.sum())
        keep &= (d >= c.near) & (d <= c.far)
        note["out_of_range"], n = n - int(keep.sum()), int(keep.sum())
    if n:
        keep = _band(d, keep, intrinsic[0, 0], intrinsic[1, 1], c)
        note["depth_outliers"], n = n - int(keep.sum()), int(keep.sum())
        keep = _in_front(d, keep, c)
        note["behind"], n = n - int(keep.sum()), int(keep.sum())
        keep = _supported(d, keep, c)
        note["spikes"], n = n - int(keep.sum()), int(keep.sum())
    note["points"] = n
    keep_full[ys, xs] = keep
    if n < c.min_points:
        dropped = ", ".join(f"{note[k]} {k.replace('_', ' ')}" for k in ("holes", "out_of_range", "depth_outliers",
                                                                          "behind", "spikes") if note[k])
        return keep_full, PartNote(**note, error=(
            f"{n} points left of {note['pixels']} mask pixels ({note['pixels'] - note['after_erosion']} eroded"
            f"{', ' + dropped if dropped else ''}); at least {c.min_points} are needed"))
    return keep_full, PartNote(**note)


# ------------------------------------------------------------------------------------------------ the scene
def _checked_masks(masks: Mapping[str, np.ndarray], shape: tuple[int, int]) -> dict[str, np.ndarray]:
    if not masks:
        raise ConfigError("no part masks given: the scene table needs at least one part")
    problems, out = [], {}
    for name, mask in masks.items():
        if not isinstance(name, str) or not name.strip() or ":" in name or "\n" in name:
            # The table's line format is "<name>: center ...": a colon or line break would end the name early.
            problems.append(f"part name {name!r}: a name is non-empty text without ':' or line breaks")
            continue
        binary, issues = as_binary_mask(mask)
        if binary is None:
            problems += [f"part {name!r}: {p}" for p in issues]
        elif binary.shape != shape:
            problems.append(f"part {name!r}: mask is {binary.shape[1]}x{binary.shape[0]}, the frame "
                            f"{shape[1]}x{shape[0]}")
        else:
            out[name] = binary  # an empty mask is no error of the call: its note says the part was not found
    if problems:
        raise ConfigError("unusable part masks: " + "; ".join(problems))
    return out


def scene_from_rgbd(frame: RgbdFrame, masks: Mapping[str, np.ndarray], *, gripper: GripperPose | None = None,
                    cleaning: Cleaning | None = None, tracker: PartTracker | None = None) -> SceneResult:
    """The scene table of ``frame`` for the parts that ``masks`` (part name → (H, W) bool or uint8 mask, in the
    table's order) cut out: per part the cleaned pixels (``clean_mask``), deprojected into the world
    (``deproject``) and fit (``part_from_points``; through ``tracker``, for a stream of frames of one episode, so that
    a part that did not turn keeps its axes). ``gripper``, the robot's own TCP pose (else ``NEUTRAL_GRIPPER``,
    flagged); ``cleaning``, the rules' settings (``Cleaning()``'s defaults when None).

    Raises ConfigError for masks that do not fit the frame or bad settings; a part that yields no row is a note."""
    c = cleaning or Cleaning()
    if problems := c.problems():
        raise ConfigError("bad cleaning settings: " + "; ".join(problems))
    checked = _checked_masks(masks, frame.depth.shape)
    depth = np.where(np.isfinite(frame.depth), frame.depth, 0.0)  # for deproject and the view rules: 0 = no return
    # A label image of the given masks, as a simulator's segmentation: the adapters' occlusion rules read one.
    ids = {name: k + 1 for k, name in enumerate(checked)}
    seg = np.zeros(depth.shape, dtype=np.int32)
    for name, mask in checked.items():
        seg[mask] = ids[name]
    parts: list[Part] = []
    notes: list[PartNote] = []
    for name, mask in checked.items():
        keep, note = clean_mask(frame.depth, mask, frame.intrinsic, c, name)
        if note.ok:
            pts = deproject(depth, keep, frame.intrinsic, frame.extrinsic)
            others = np.array([i for n, i in ids.items() if n != name], dtype=np.int32)
            occluded = is_occluded(Outline(mask, depth, seg), others)
            try:
                part = (tracker.from_points(name, pts, occluded) if tracker is not None else
                        part_from_points(name, pts, source=POINTS_OCCLUDED if occluded else POINTS))
                parts.append(part)
                note = replace(note, source=part.source)
            except DegenerateCloudError as e:
                note = replace(note, error=f"no box from the points: {e}")
        notes.append(note)
    if tracker is not None:
        tracker.remember(parts)
    outlines = {n: Outline(seg == i, depth, seg) for n, i in ids.items()}
    seen = view_notes(outlines, {n: np.array([i]) for n, i in ids.items()}, np.zeros(0, np.int32),
                      np.zeros(0, np.int32))
    frame_notes = list(frame.notes)
    if frame.world_is_camera:
        frame_notes.append("no extrinsic: the world frame is the camera's (x right, y down, z forward), so 'up' is "
                           "-y and the table's up-facing conventions do not hold; give the camera's pose")
    if gripper is None:
        frame_notes.append("the gripper row is a stand-in (open, pointing down, at the world origin); pass the "
                           "robot's own TCP pose")
    scene = SceneInfo(tuple(parts), NEUTRAL_GRIPPER if gripper is None else gripper, seen)
    return SceneResult(scene, tuple(notes), gripper is None, frame.camera, frame.stamp_ns, tuple(frame_notes))


__all__ = ["Cleaning", "IDENTITY_EXTRINSIC", "NEUTRAL_GRIPPER", "PartNote", "RgbdFrame", "SceneResult",
           "as_world_to_camera", "clean_mask", "frame_from_observation", "intrinsic_problems", "rigid_problems",
           "scene_from_rgbd", "scene_text"]
