"""What the camera sees of a part: whether something in front of it hides some of it (``occluded_outline``,
``touches_border``; a table row of a partly hidden part is a rougher estimate), and what the camera shows that the
scene table does not: short, frame-true statements ("the gripper hides part of
the carrot", "the carrot is held between the gripper's fingers") computed from a frame's segmentation and depth and
the simulator's contact state.

A teacher that sees pixels (a VLM) reads these things off the image itself; the scripted oracle reads no pixels,
so the loop hands it these notes beside the image (``Conversation.seen``) and stores them with the round's scene
(``SceneInfo.seen``). They never enter the prompt text, whose format is the paper's. Only what is true in that
frame is said: a hider must stand in front of the part by ``IN_FRONT`` (two touching parts at one depth do not
hide each other), and cover more of its outline than the share that marks a table row as occluded.

Pure numpy and OpenCV's morphology on pixels: no simulator is imported here.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping

import numpy as np

# A part whose outline is covered, for more than this share, by something nearer to the camera (the robot, another
# part), or that the image's border cuts, counts as partly occluded: its box then comes from what stays visible.
OCCLUDED_OUTLINE = 0.1
IN_FRONT = 0.01  # m nearer to the camera than the part's own pixels beside it
MIN_SEEN_PIXELS = 30  # fewer pixels than this: the camera sees almost none of the part
RING = 2  # px: the outline ring examined around a part's mask
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)  # the 4-neighbour step


class Outline:
    """A part's outline in one frame: the ``ring`` pixels around its mask, and at those with a depth return their
    segmentation id, their depth and the farthest depth of the part's own pixels beside them. Computed once per part
    and frame (the morphology is the costly step), then read by every ``cover`` query: the table's occlusion test
    and the view notes ask of the same outline with other ids and margins."""

    def __init__(self, mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, ring: int = RING) -> None:
        import cv2

        mask = np.asarray(mask, dtype=bool)
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        self.area = int(np.count_nonzero(mask))  # the mask's pixels
        empty = np.zeros(0)
        self.n, self.ids, self.depth, self.beside = 0, np.zeros(0, seg.dtype), empty, empty
        self.border, self.bounds = False, (0, 0, 0, 0)
        if not self.area:
            return
        h, w = mask.shape
        top, bottom, left, right = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
        self.border = top == 0 or left == 0 or bottom == h - 1 or right == w - 1  # the image's edge cuts it
        self.bounds = (top, bottom + 1, left, right + 1)  # its box: rows, then columns, end-exclusive
        # Only the mask's box widened by the ring and the max filter's reach is looked at: the part's neighbourhood.
        m = 2 * ring + 1
        win = np.s_[max(0, top - m):min(h, bottom + m + 1), max(0, left - m):min(w, right + m + 1)]
        mask, depth, seg = mask[win], np.asarray(depth)[win], np.asarray(seg)[win]
        # The ring: pixels within ``ring`` 4-neighbour steps of the mask (city-block distance), outside it. OpenCV's
        # morphology: scipy.ndimage's gives the same pixels (tests/sim/test_view.py) in twice the time.
        grown = cv2.dilate(mask.view(np.uint8), _CROSS, iterations=ring, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        ring_px = grown.view(bool) & ~mask
        self.n = int(np.count_nonzero(ring_px))
        # At those with a depth return: the farthest of the part's own pixels within ``ring`` in x and y.
        beside = cv2.dilate(np.where(mask, depth, 0.0), np.ones((m, m), np.uint8), borderType=cv2.BORDER_CONSTANT,
                            borderValue=0)
        at = ring_px & (depth > 0)
        self.ids, self.depth, self.beside = seg[at], depth[at], beside[at]

    def cover(self, groups: Mapping[str, np.ndarray], in_front: float = IN_FRONT) -> dict[str, float]:
        """Per group of segmentation ids, the share of the outline it covers at least ``in_front`` nearer to the
        camera than the part's farthest pixel next to it."""
        if self.n == 0:
            return dict.fromkeys(groups, 0.0)
        front = self.depth < self.beside - in_front
        if not front.any():
            return dict.fromkeys(groups, 0.0)
        # The few pixels in front, counted per id once; a group's count is the sum over its ids (np.isin per group
        # cost ~50 us a call on these few pixels, np.unique ~20 us).
        per_id = Counter(self.ids[front].tolist())
        return {g: float(sum(per_id.get(i, 0) for i in _id_set(gids))) / self.n for g, gids in groups.items()}


def _id_set(ids) -> frozenset:
    """A group's segmentation ids as a set: as given when a set already (``view_notes`` makes them once a frame)."""
    return ids if isinstance(ids, frozenset) else frozenset(np.asarray(ids).ravel().tolist())


def outline_cover(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, groups: Mapping[str, np.ndarray],
                  ring: int = RING, in_front: float = IN_FRONT) -> dict[str, float]:
    """Per group of segmentation ids, the share of the part's outline (the ``ring`` pixels around ``mask``) that
    the group covers at least ``in_front`` nearer to the camera than the part's farthest pixel next to it. One
    morphology pass for all groups (``Outline``, to ask it again)."""
    return Outline(mask, depth, seg, ring).cover(groups, in_front)


def occluded_outline(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids, ring: int = RING) -> float:
    """Fraction of a part's outline covered by an occluder *in front of* the part: nearer to the camera than the
    part's own pixels next to it (an arm behind the part does not count)."""
    return Outline(mask, depth, seg, ring).cover({"occluder": np.asarray(occluder_ids)}, in_front=0.0)["occluder"]


def touches_border(mask: np.ndarray) -> bool:
    """The part runs off the image: the camera cannot see all of it."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def is_occluded(outline: Outline, occluder_ids) -> bool:
    """The part's table row is a rougher estimate: the image's border cuts it, or occluders in front of it cover
    more than ``OCCLUDED_OUTLINE`` of its outline."""
    return outline.border or outline.cover({"o": np.asarray(occluder_ids)}, in_front=0.0)["o"] > OCCLUDED_OUTLINE


def _same_object(a: str, b: str) -> bool:
    # "spoon handle" and "spoon bowl", "drawer handle" and "drawer front": one object's parts touch by design.
    return a.split()[0] == b.split()[0]


def view_notes(outlines: Mapping[str, Outline], parts: Mapping[str, np.ndarray], gripper_ids: np.ndarray,
               arm_ids: np.ndarray, held: Iterable[str] = ()) -> tuple[str, ...]:
    """What the frame shows of each part beyond its table row, as clauses ("the gripper hides part of the carrot").

    ``outlines`` holds each part's ``Outline`` in the frame, ``parts`` its segmentation ids, in the same order;
    ``gripper_ids`` and ``arm_ids`` the robot's (the hand and fingers, the rest of the arm); ``held`` names the parts
    the fingers hold (from the simulator's contacts)."""
    held = set(held)
    notes = []
    # Each group's ids as a set once, not once per part that asks of it.
    id_sets = {name: _id_set(ids) for name, ids in parts.items()}
    robot = {"the gripper": _id_set(gripper_ids), "the robot arm": _id_set(arm_ids)}
    for name in parts:
        if name in held:
            notes.append(f"the {name} is held between the gripper's fingers")
        outline = outlines[name]
        if outline.area < MIN_SEEN_PIXELS:
            notes.append(f"the camera sees almost none of the {name}")
            continue
        groups = dict(robot)
        groups.update({f"the {o}": id_sets[o] for o in parts if o != name and not _same_object(o, name)})
        cover = outline.cover({g: i for g, i in groups.items() if len(i)})
        notes.extend(f"{who} hides part of the {name}" for who, share in cover.items() if share > OCCLUDED_OUTLINE)
        if outline.border:
            notes.append(f"the {name} runs off the edge of the image")
    return tuple(notes)


__all__ = ["IN_FRONT", "MIN_SEEN_PIXELS", "OCCLUDED_OUTLINE", "Outline", "is_occluded", "occluded_outline",
           "outline_cover", "touches_border", "view_notes"]
