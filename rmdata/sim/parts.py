"""What both adapters do the same way with a part's segmented pixels: tell whether something in front of it hides some
of it (``occluded_outline``, ``touches_border``), keep its axes from flipping between rounds (``PartTracker``), and
give the scene table with or without the exact boxes beside it (``ExactBoxes``).

Pure numpy/scipy on pixels and Parts: no simulator is imported here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rmdata.axes import follow_prior, part_from_points, share_inside
from rmdata.records import Part, SceneInfo

# A part whose outline is covered, for more than this share, by something nearer to the camera (the robot, another
# part), or that the image's border cuts, counts as partly occluded: its box then comes from what stays visible.
OCCLUDED_OUTLINE = 0.1
POINTS = "points"
POINTS_OCCLUDED = "points-occluded"  # Part.source of a points estimate of a partly occluded part
# A partly occluded part whose visible points all lie in last round's box (within HOLD_MARGIN) did not move: last
# round's box stays. A box of what stays visible would shrink it (a cube cut by the arm reads 4 x 3 x 2.6 cm), and
# its extents would reorder its axes.
HOLD_MARGIN = 0.003  # m
HOLD_SHARE = 0.97


def occluded_outline(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids, ring: int = 2) -> float:
    """Fraction of a part's outline (the ``ring`` pixels around its mask) covered by an occluder *in front of* the
    part: nearer to the camera than the part's own pixels next to it (an arm behind the part does not count)."""
    from scipy.ndimage import binary_dilation, grey_dilation

    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return 0.0
    # Work on the part's neighbourhood only (a part covers a few hundred of 65k pixels: 50x less morphology); the
    # margin keeps every outline pixel and its depth window inside the crop.
    m = 2 * ring + 1
    y0, y1 = max(0, ys.min() - m), min(mask.shape[0], ys.max() + m + 1)
    x0, x1 = max(0, xs.min() - m), min(mask.shape[1], xs.max() + m + 1)
    mask, depth, seg = mask[y0:y1, x0:x1], depth[y0:y1, x0:x1], seg[y0:y1, x0:x1]
    outline = binary_dilation(mask, iterations=ring) & ~mask
    n = int(outline.sum())
    if n == 0:
        return 0.0
    beside = grey_dilation(np.where(mask, depth, 0.0), size=2 * ring + 1)  # the part's farthest depth nearby
    front = outline & np.isin(seg, occluder_ids) & (depth > 0) & (depth < beside)
    return float(front.sum()) / n


def touches_border(mask: np.ndarray) -> bool:
    """The part runs off the image: the camera cannot see all of it."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def is_occluded(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids) -> bool:
    return touches_border(mask) or occluded_outline(mask, depth, seg, occluder_ids) > OCCLUDED_OUTLINE


class PartTracker:
    """Each part's last reported axes, per simulator instance (``reset`` at every episode's reset).

    Among symmetry-equivalent axes (a cube's faces, a disc's in-plane directions) and signs the estimate's choice is
    arbitrary, and without memory it flips between rounds while the part stands still. Given the last Part, the
    estimate keeps its labelling and signs (``follow_prior``) unless the part really turned, and a partly occluded
    part whose visible points lie in its last box keeps that box (``HOLD_MARGIN``). A part's first estimate of an
    episode uses the fixed rule of ``rmdata.axes``, so the same seed and moves give the same table; the adapters put
    the tracker in their snapshots, so a restored scene reads as it did.
    """

    def __init__(self) -> None:
        self._last: dict[str, Part] = {}

    def reset(self) -> None:
        self._last.clear()

    def from_points(self, name: str, points: np.ndarray, occluded: bool) -> Part:
        """The part's box from its visible points, labelled as last round's where it did not turn (raises
        ``rmdata.axes.DegenerateCloudError`` as ``part_from_points`` does); partly occluded and still, last round's
        box."""
        prior = self._last.get(name)
        if occluded and prior is not None and len(points) and share_inside(points, prior, HOLD_MARGIN) >= HOLD_SHARE:
            return replace(prior, n_points=len(points), source=POINTS_OCCLUDED)
        return part_from_points(name, points, source=POINTS_OCCLUDED if occluded else POINTS, prior=prior)

    def from_exact(self, part: Part) -> Part:
        """An exact box standing in for a hidden part, labelled as last round's (the row must not flip because its
        source changed)."""
        prior = self._last.get(part.name)
        return part if prior is None else follow_prior(prior, part)

    def remember(self, parts) -> None:
        """What this round's table reported: the next round's priors."""
        for p in parts:
            self._last[p.name] = p

    def snapshot(self) -> dict[str, Part]:
        return dict(self._last)

    def restore(self, snapshot: dict[str, Part]) -> None:
        self._last = dict(snapshot)


__all__ = ["OCCLUDED_OUTLINE", "POINTS", "POINTS_OCCLUDED", "PartTracker", "is_occluded", "occluded_outline",
           "touches_border"]


class ExactBoxes:
    """``scene`` and ``scene_with_truth`` for an adapter whose ``_scene(obs, truth)`` returns the scene table and, when
    ``truth``, the exact boxes of the same frame."""

    def _scene(self, obs, truth: bool) -> tuple[SceneInfo, list[Part]]:
        raise NotImplementedError

    def scene(self, obs) -> SceneInfo:
        return self._scene(obs, truth=False)[0]

    def scene_with_truth(self, obs) -> tuple[SceneInfo, SceneInfo]:
        """The scene table exactly as ``scene`` gives it (the part tracker advances the same way), and the exact
        boxes of the same moment (what ``scene_source="mesh"`` gives): for measuring the estimates."""
        est, exact = self._scene(obs, truth=True)
        return est, SceneInfo(tuple(exact), est.gripper)

