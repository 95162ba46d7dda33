"""What both adapters do the same way with a part's estimate: keep its axes from flipping between rounds
(``PartTracker``), and give the scene table, with what the image shows beyond it (``rmdata.sim.view``), with or
without the exact boxes beside it (``ExactBoxes``).

Pure numpy on Parts: no simulator is imported here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rmdata.records import Part, SceneInfo
from rmdata.scene.fit import follow_prior, part_from_points, share_inside
from rmdata.sim.view import Outline, view_notes

POINTS = "points"
POINTS_OCCLUDED = "points-occluded"  # Part.source of a points estimate of a partly occluded part
# A partly occluded part whose visible points all lie in last round's box (within HOLD_MARGIN) did not move: last
# round's box stays. A box of what stays visible would shrink it (a cube cut by the arm reads 4 x 3 x 2.6 cm), and
# its extents would reorder its axes.
HOLD_MARGIN = 0.003  # m
HOLD_SHARE = 0.97


class PartTracker:
    """Each part's last reported axes, per simulator instance (``reset`` at every episode's reset).

    Among symmetry-equivalent axes (a cube's faces, a disc's in-plane directions) and signs the estimate's choice is
    arbitrary, and without memory it flips between rounds while the part stands still. Given the last Part, the
    estimate keeps its labelling and signs (``follow_prior``) unless the part really turned, and a partly occluded
    part whose visible points lie in its last box keeps that box (``HOLD_MARGIN``). A part's first estimate of an
    episode uses the fixed rule of ``rmdata.scene.fit``, so the same seed and moves give the same table; the adapters
    put the tracker in their snapshots, so a restored scene reads as it did.
    """

    def __init__(self) -> None:
        self._last: dict[str, Part] = {}

    def reset(self) -> None:
        self._last.clear()

    def from_points(self, name: str, points: np.ndarray, occluded: bool) -> Part:
        """The part's box from its visible points, labelled as last round's where it did not turn (raises
        ``rmdata.scene.fit.DegenerateCloudError`` as ``part_from_points`` does); partly occluded and still, last round's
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


__all__ = ["ExactBoxes", "POINTS", "POINTS_OCCLUDED", "PartTracker"]


class ExactBoxes:
    """``scene`` and ``scene_with_truth`` for an adapter whose ``_scene(obs, truth)`` returns the scene table and, when
    ``truth``, the exact boxes of the same frame; ``_view_ids()`` the segmentation ids of each part, of the gripper
    and of the rest of the arm, and ``_held_parts()`` the parts the fingers hold (for ``SceneInfo.seen``)."""

    def _scene(self, obs, truth: bool) -> tuple[SceneInfo, list[Part]]:
        raise NotImplementedError

    def _view_ids(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _held_parts(self) -> set[str]:
        return set()

    def _part_pixels(self, obs) -> dict[str, np.ndarray]:
        """Each part's pixels in ``obs`` (bool masks), from its segmentation."""
        raise NotImplementedError

    def _masks(self, obs) -> dict[str, np.ndarray]:
        """``_part_pixels(obs)``, computed once per frame: the table's fits and the view notes both need them. Kept
        for the last frame's segmentation array (by identity) and read-only, as they are shared."""
        cached = getattr(self, "_mask_cache", None)
        if cached is not None and cached[0] is obs.segmentation:
            return cached[1]
        masks = self._part_pixels(obs)
        for m in masks.values():
            m.flags.writeable = False
        self._mask_cache = (obs.segmentation, masks)
        return masks

    def _outline(self, obs, name: str) -> Outline:
        """The part's ``Outline`` in ``obs``, computed once per frame: the table's occlusion test and the view notes
        both read it. Kept, like ``_masks``, for the last frame's segmentation array (by identity)."""
        cached = getattr(self, "_outline_cache", None)
        if cached is None or cached[0] is not obs.segmentation:
            cached = self._outline_cache = (obs.segmentation, {})
        if name not in cached[1]:
            cached[1][name] = Outline(self._masks(obs)[name], obs.depth, obs.segmentation)
        return cached[1][name]

    def part_masks(self, obs) -> dict[str, np.ndarray]:
        """Every named part's pixels in ``obs``, in the task's order (the Simulator seam's hook; the caller's own
        copies)."""
        return {name: m.copy() for name, m in self._masks(obs).items()}

    def _seen(self, obs) -> tuple[str, ...]:
        parts, gripper, arm = self._view_ids()
        return view_notes({name: self._outline(obs, name) for name in parts}, parts, gripper, arm, self._held_parts())

    def scene(self, obs) -> SceneInfo:
        return replace(self._scene(obs, truth=False)[0], seen=self._seen(obs))

    def scene_with_truth(self, obs) -> tuple[SceneInfo, SceneInfo]:
        """The scene table exactly as ``scene`` gives it (the part tracker advances the same way), and the exact
        boxes of the same moment (what ``scene_source="mesh"`` gives): for measuring the estimates."""
        est, exact = self._scene(obs, truth=True)
        est = replace(est, seen=self._seen(obs))
        return est, SceneInfo(tuple(exact), est.gripper)
