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

Pure numpy on pixels, the outline in one compiled pass (``rmdata.scene.kernels.outline_ring``): no simulator is
imported here.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Mapping

import numpy as np

# A part whose outline is covered, for more than this share, by something nearer to the camera (the robot, another
# part), or that the image's border cuts, counts as partly occluded: its box then comes from what stays visible.
OCCLUDED_OUTLINE = 0.1
IN_FRONT = 0.01  # m nearer to the camera than the part's own pixels beside it
MIN_SEEN_PIXELS = 30  # fewer pixels than this: the camera sees almost none of the part
RING = 2  # px: the outline ring examined around a part's mask


class Outline:
    """A part's outline in one frame: the ``ring`` pixels around its mask, and at those with a depth return their
    segmentation id, their depth and the farthest depth of the part's own pixels beside them. Computed once per part
    and frame (the morphology is the costly step), then read by every ``cover`` query: the table's occlusion test
    and the view notes ask of the same outline with other ids and margins."""

    def __init__(self, mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, ring: int = RING) -> None:
        # One compiled pass over the mask's neighbourhood (``outline_ring``; tests/sim/test_view.py holds it to
        # scipy's morphology): numpy's dilation and max filter on the crop took ~0.1 ms a part, in a dozen calls.
        from rmdata.scene.kernels import outline_ring

        # area: the mask's pixels; border: whether it touches one; bounds: its box (rows, then columns, end-exclusive)
        self.n, self.ids, self.depth, self.beside, self.area, self.border, self.bounds = outline_ring(
            np.asarray(mask, dtype=np.bool_), depth, seg, ring)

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


def occluded_outline(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids, ring: int = RING,
                     outline: Outline | None = None) -> float:
    """Fraction of a part's outline covered by an occluder *in front of* the part: nearer to the camera than the
    part's own pixels next to it (an arm behind the part does not count). ``outline``: the mask's, if at hand."""
    outline = outline if outline is not None else Outline(mask, depth, seg, ring)
    return outline.cover({"occluder": np.asarray(occluder_ids)}, in_front=0.0)["occluder"]


def touches_border(mask: np.ndarray) -> bool:
    """The part runs off the image: the camera cannot see all of it."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def is_occluded(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids,
                outline: Outline | None = None) -> bool:
    outline = outline if outline is not None else Outline(mask, depth, seg)
    return outline.border or occluded_outline(mask, depth, seg, occluder_ids, outline=outline) > OCCLUDED_OUTLINE


def _same_object(a: str, b: str) -> bool:
    # "spoon handle" and "spoon bowl", "drawer handle" and "drawer front": one object's parts touch by design.
    return a.split()[0] == b.split()[0]


def view_notes(depth: np.ndarray, seg: np.ndarray, parts: Mapping[str, np.ndarray], gripper_ids: np.ndarray,
               arm_ids: np.ndarray, held: Iterable[str] = (),
               masks: Mapping[str, np.ndarray] | None = None,
               outline_of: Callable[[str], Outline] | None = None) -> tuple[str, ...]:
    """What the frame shows of each part beyond its table row, as clauses ("the gripper hides part of the carrot").

    ``parts`` maps a part name to its segmentation ids, ``gripper_ids`` and ``arm_ids`` the robot's (the hand and
    fingers, the rest of the arm); ``held`` names the parts the fingers hold (from the simulator's contacts);
    ``masks``, each part's pixels where the caller has them already (else they come from ``parts``' ids);
    ``outline_of``, a part's ``Outline`` (of those masks) where the caller keeps them."""
    held = set(held)
    notes = []
    # Each group's ids as a set once, not once per part that asks of it.
    id_sets = {name: _id_set(ids) for name, ids in parts.items()}
    robot = {"the gripper": _id_set(gripper_ids), "the robot arm": _id_set(arm_ids)}
    for name, ids in parts.items():
        if name in held:
            notes.append(f"the {name} is held between the gripper's fingers")
        mask = masks[name] if masks is not None else np.isin(seg, ids)
        outline = outline_of(name) if outline_of is not None else Outline(mask, depth, seg)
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
