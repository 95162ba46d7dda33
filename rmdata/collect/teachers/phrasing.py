"""The scripted oracle's phrasings: several ways to say each frequent sentence, one chosen per episode by its seed.

A model trained on one fixed sentence per situation learns the sentence, not the reasoning. ``Voice`` keeps one
phrasing per sentence kind for a whole episode (a teacher speaks alike within one dialogue) and draws another for
the next episode, reproducibly from the episode's seed. Every phrasing of a kind carries the same numbers, so the
reasoning stays checkable whichever is used; the sentences that others read back (the table restatement, parsed by
the scripted annotator, and the target line, read by the audit) have their forms in ``rmdata.dialogue.reasoning``.
"""

from __future__ import annotations

import random

from rmdata.dialogue.reasoning import PART_LINES

PHRASES: dict[str, tuple[str, ...]] = {
    "part": PART_LINES,
    "task": (
        "Scene analysis: the task is to {instruction}.",
        "The task is to {instruction}; first, what the scene holds.",
        "Task: {instruction}; reading the scene information first.",
    ),
    "gripper": (
        "The gripper is at {position}, pointing along {longitudinal}, and it is {state}.",
        "The gripper stands at {position} with its longitudinal axis along {longitudinal}; it is {state}.",
        "Gripper: at {position}, longitudinal axis {longitudinal}, {state}.",
    ),
    "seen": (
        "In the image, {clause}.",
        "The image shows that {clause}.",
        "From the camera image: {clause}.",
    ),
    "keep_plan": (
        "I keep to the plan of my first answer and go on with the step the scene is at.",
        "The plan from my first answer still holds; I continue from the step the scene shows.",
        "Same plan as before; I pick it up at the step the scene is at now.",
    ),
    "down_axes": (
        "Axes: for a table-top grasp the gripper longitudinal axis is [0, 0, -1] (pointing down). The gripper "
        "lateral (binormal) axis must be perpendicular to the {part}'s longitudinal axis: {why}.",
        "Axes: the gripper points straight down, longitudinal axis [0, 0, -1], as a table-top grasp needs; its "
        "lateral (binormal) axis must be perpendicular to the {part}'s longitudinal axis: {why}.",
        "Orientation: pointing down ([0, 0, -1]) for a grasp from above, with the binormal (lateral) axis "
        "perpendicular to the {part}'s longitudinal axis: {why}.",
    ),
    "rests": (
        "Since the {part} rests on the table (z = 0), its top is at about {top:.3f} m; {why}.",
        "The {part} sits on the table (z = 0), so its top is at about {top:.3f} m; {why}.",
        "Resting on the table (z = 0), the {part} reaches up to about z = {top:.3f}; {why}.",
    ),
    "above": (
        "Current step 1: move above the {part}. To avoid a collision I add an offset of {clear:.2f} m above its "
        "top: z = {top:.3f} + {clear:.2f} = {z:.3f}.",
        "Current step 1: go above the {part}, {clear:.2f} m over its top so that nothing is hit on the way: "
        "z = {top:.3f} + {clear:.2f} = {z:.3f}.",
        "Current step 1: first the point above the {part}; with {clear:.2f} m of clearance over its top that is "
        "z = {top:.3f} + {clear:.2f} = {z:.3f}.",
    ),
    "held": (
        "The {part} is held in the gripper; its bottom is {below:.3f} m below the gripper. It goes to {where}, "
        "whose surface is at about {top:.3f} m.",
        "The gripper holds the {part}, whose bottom hangs {below:.3f} m below it. Its destination is {where}, "
        "with its surface at about {top:.3f} m.",
        "Held: the {part}, its bottom {below:.3f} m under the gripper. Destination: {where}, surface at about "
        "{top:.3f} m.",
    ),
    "slide": (
        "The drawer slides along {u} (from the cabinet's centre out through the drawer front). The handle bar "
        "runs along {bar}.",
        "From the cabinet's centre out through the drawer front, the drawer slides along {u}; the handle bar "
        "runs along {bar}.",
        "Sliding direction of the drawer: {u} (cabinet centre to drawer front). Handle bar direction: {bar}.",
    ),
    "bar_axes": (
        "Axes: to reach the handle from the front the gripper longitudinal axis points {aim}: {l}. Its lateral "
        "(binormal) axis must be perpendicular to the handle bar, so that the fingers close across it, and to the "
        "pointing direction: {l} x {bar} gives {b}.",
        "Axes: the gripper comes at the handle from the front, its longitudinal axis pointing {aim}: {l}. The "
        "fingers must close across the bar, so the binormal is perpendicular to both the bar and the pointing "
        "direction: {l} x {bar} gives {b}.",
        "Orientation: longitudinal axis {l}, pointing {aim}, to reach the handle from the front; binormal "
        "perpendicular to the bar (the fingers close across it) and to the pointing direction: {l} x {bar} gives "
        "{b}.",
    ),
    "face": (
        "The cabinet's front face is at {face:.3f} m along {u}; the drawer front stands {out:.3f} m out of it.",
        "Along {u} the cabinet's front face lies at {face:.3f} m, and the drawer front sticks out {out:.3f} m "
        "beyond it.",
        "Cabinet front face: {face:.3f} m along {u}; the drawer front is {out:.3f} m out of it.",
    ),
}


class Voice:
    """One phrasing per sentence kind for the episode whose seed it was made with."""

    def __init__(self, seed: int | str = 0):
        self.seed = seed
        self._chosen: dict[str, int] = {}

    def variant(self, kind: str) -> int:
        if kind not in self._chosen:
            # A string seed: Python hashes it the same way in every process (no PYTHONHASHSEED dependence).
            self._chosen[kind] = random.Random(f"voice-{self.seed}-{kind}").randrange(len(PHRASES[kind]))
        return self._chosen[kind]

    def phrase(self, kind: str, **fields) -> str:
        return PHRASES[kind][self.variant(kind)].format(**fields)


__all__ = ["PHRASES", "Voice"]
