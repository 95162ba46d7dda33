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

Pure numpy/scipy on pixels: no simulator is imported here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

# A part whose outline is covered, for more than this share, by something nearer to the camera (the robot, another
# part), or that the image's border cuts, counts as partly occluded: its box then comes from what stays visible.
OCCLUDED_OUTLINE = 0.1
IN_FRONT = 0.01  # m nearer to the camera than the part's own pixels beside it
MIN_SEEN_PIXELS = 30  # fewer pixels than this: the camera sees almost none of the part
RING = 2  # px: the outline ring examined around a part's mask


def outline_cover(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, groups: Mapping[str, np.ndarray],
                  ring: int = RING, in_front: float = IN_FRONT) -> dict[str, float]:
    """Per group of segmentation ids, the share of the part's outline (the ``ring`` pixels around ``mask``) that
    the group covers at least ``in_front`` nearer to the camera than the part's farthest pixel next to it. One
    morphology pass for all groups."""
    from scipy.ndimage import binary_dilation, grey_dilation

    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return dict.fromkeys(groups, 0.0)
    m = 2 * ring + 1  # crop to the part's neighbourhood: a part covers a few hundred of 65k pixels
    y0, y1 = max(0, ys.min() - m), min(mask.shape[0], ys.max() + m + 1)
    x0, x1 = max(0, xs.min() - m), min(mask.shape[1], xs.max() + m + 1)
    mask, depth, seg = mask[y0:y1, x0:x1], depth[y0:y1, x0:x1], seg[y0:y1, x0:x1]
    outline = binary_dilation(mask, iterations=ring) & ~mask
    n = int(outline.sum())
    if n == 0:
        return dict.fromkeys(groups, 0.0)
    beside = grey_dilation(np.where(mask, depth, 0.0), size=2 * ring + 1)
    front = outline & (depth > 0) & (depth < beside - in_front)
    return {g: float((front & np.isin(seg, ids)).sum()) / n for g, ids in groups.items()}


def occluded_outline(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids, ring: int = RING) -> float:
    """Fraction of a part's outline covered by an occluder *in front of* the part: nearer to the camera than the
    part's own pixels next to it (an arm behind the part does not count)."""
    return outline_cover(mask, depth, seg, {"occluder": np.asarray(occluder_ids)}, ring, in_front=0.0)["occluder"]


def touches_border(mask: np.ndarray) -> bool:
    """The part runs off the image: the camera cannot see all of it."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def is_occluded(mask: np.ndarray, depth: np.ndarray, seg: np.ndarray, occluder_ids) -> bool:
    return touches_border(mask) or occluded_outline(mask, depth, seg, occluder_ids) > OCCLUDED_OUTLINE


def _same_object(a: str, b: str) -> bool:
    # "spoon handle" and "spoon bowl", "drawer handle" and "drawer front": one object's parts touch by design.
    return a.split()[0] == b.split()[0]


def view_notes(depth: np.ndarray, seg: np.ndarray, parts: Mapping[str, np.ndarray], gripper_ids: np.ndarray,
               arm_ids: np.ndarray, held: Iterable[str] = ()) -> tuple[str, ...]:
    """What the frame shows of each part beyond its table row, as clauses ("the gripper hides part of the carrot").

    ``parts`` maps a part name to its segmentation ids, ``gripper_ids`` and ``arm_ids`` the robot's (the hand and
    fingers, the rest of the arm); ``held`` names the parts the fingers hold (from the simulator's contacts)."""
    held = set(held)
    notes = []
    for name, ids in parts.items():
        if name in held:
            notes.append(f"the {name} is held between the gripper's fingers")
        mask = np.isin(seg, ids)
        if int(mask.sum()) < MIN_SEEN_PIXELS:
            notes.append(f"the camera sees almost none of the {name}")
            continue
        groups = {"the gripper": gripper_ids, "the robot arm": arm_ids}
        groups.update({f"the {o}": oids for o, oids in parts.items() if o != name and not _same_object(o, name)})
        cover = outline_cover(mask, depth, seg, {g: np.asarray(i) for g, i in groups.items() if len(i)})
        notes.extend(f"{who} hides part of the {name}" for who, share in cover.items() if share > OCCLUDED_OUTLINE)
        if touches_border(mask):
            notes.append(f"the {name} runs off the edge of the image")
    return tuple(notes)


__all__ = ["IN_FRONT", "MIN_SEEN_PIXELS", "OCCLUDED_OUTLINE", "is_occluded", "occluded_outline", "outline_cover",
           "touches_border", "view_notes"]
