"""The scripted oracle's mistakes, made the way a model makes them: *in the reasoning*. Each kind is a misreading
of the scene table that the oracle then reasons from faithfully, so its text computes exactly the wrong value it
outputs, and a reader (the annotator, a person) can find the mistake by comparing the reasoning with the table:

- ``off_xy``: it misreads the manipulated part's centre x or y, either way, by 2-6 cm;
- ``too_low``: it reads a resting part 1.5-4 cm shorter than the table says, its bottom still on its support (its top,
  grasp and clearances come out low; never a part sunk into the table); a handle, which rests on nothing, it reads
  that much lower;
- ``wrong_axis``: it takes the part's binormal for its longitudinal axis (the fingers then close along the part);
- ``early_close``: it misjudges the gripper, right above the part, to be at the grasp height already, and closes
  it where it is (a standalone step, as the base prompt asks), still above the part.

Mistakes are made while the gripper is open (approaching), where a corrected one teaches something (closing a
drawer, approached with a closed fist, misreads the handle's place); a kind that
would change nothing in a given round (a wrong axis on a cube, an early close with nothing below) is not offered;
``ScriptedTeacher`` also checks that the misread answer differs from the true one.

Every magnitude, axis and sign is drawn per mistake from the teacher's stream, which ``ScriptedTeacher`` seeds with
the task's first prompt beside the seeds: so the schedule (which round errs, and how) differs from task to task at
one seed, as a real teacher's would.
"""

from __future__ import annotations

import random
from dataclasses import replace

import numpy as np

from rmdata.collect.teachers.geometry import (
    ALIGN_XY,
    GRASP_PARTS,
    binormal_fit,
    find_part,
    grasp_binormal,
    grasp_height,
)
from rmdata.dialogue.instruction import Plan
from rmdata.records import Part, SceneInfo

NOISE_KINDS = ("too_low", "off_xy", "wrong_axis", "early_close")
OFF_M = (0.02, 0.06)  # m: how far off a misread centre is, drawn uniformly
LOW_M = (0.015, 0.04)  # m: how much shorter (or, a handle, lower) a part is read, drawn uniformly
SHORT_SHARE = 0.6  # a part is never read shorter by more than this share of its height (a 4 cm cube, by 2.4 cm)
UPRIGHT_Z = 0.9  # a part's axis this near the vertical is the one its height is measured along


def _height_axis(p: Part) -> int | None:
    """The index (into size) of the part's axis that stands vertical, or None for a part lying askew."""
    z = [abs(float(a[2])) for a in (p.longitudinal, p.binormal, p.normal)]
    i = int(np.argmax(z))
    return i if z[i] >= UPRIGHT_Z else None


def _elongated(p: Part) -> bool:
    return float(p.size.max()) >= 1.3 * float(p.size.min())


def applicable(kind: str, scene: SceneInfo, part: Part, plan_kind: str = "place") -> bool:
    g = scene.gripper
    if g.closed:
        # Mistakes while carrying (a part released too low, beside its target) can leave a scene no hint can mend
        # within the round budget; the approach is where a corrected mistake teaches something. Closing a drawer
        # is done with a fist that carries nothing: there the whole approach is made closed, and a misread handle
        # sends the push beside or below the line it should take.
        return plan_kind == "close" and kind in ("off_xy", "too_low")
    if kind == "too_low":
        i = _height_axis(part)
        return i is not None and SHORT_SHARE * float(part.size[i]) >= LOW_M[0]
    if kind == "wrong_axis":
        # A part standing upright (a can) is closed across by any horizontal lateral axis: taking another of its
        # axes for the long one changes nothing a hint could name.
        return _elongated(part) and abs(float(part.longitudinal[2])) < UPRIGHT_Z
    if kind == "early_close":
        grasp_z, _ = grasp_height(part)
        over = float(np.linalg.norm(g.position[:2] - part.center[:2])) <= ALIGN_XY
        turned = binormal_fit(part, g.binormal, grasp_binormal(part, g.binormal)[0])[0]  # else it would turn first
        return over and turned and g.position[2] > grasp_z + 0.03
    return True


def manipulated_part(plan: Plan, scene: SceneInfo) -> Part | None:
    try:
        return find_part(scene, plan.source, ("handle",) + GRASP_PARTS)
    except ValueError:
        return None


def choose(rng: random.Random, plan: Plan, scene: SceneInfo, made: frozenset[str] = frozenset()) -> str | None:
    """A mistake kind that applies to this round, none of ``made`` (the kinds already made in the episode: a
    teacher corrected once does not misread the same way again)."""
    part = manipulated_part(plan, scene)
    if part is None:
        return None
    kinds = [k for k in NOISE_KINDS if k not in made and applicable(k, scene, part, plan.kind)]
    return rng.choice(kinds) if kinds else None


def misread(kind: str, plan: Plan, scene: SceneInfo, rng: random.Random) -> SceneInfo:
    """The scene as the oracle misreads it when it makes mistake ``kind`` (``early_close`` misreads no number: it is a
    misjudgement of the solver, ``_Solver(misjudge_height=True)``)."""
    part = manipulated_part(plan, scene)
    if part is None or kind == "early_close":
        return scene
    if kind == "off_xy":
        c = part.center.copy()
        c[rng.choice((0, 1))] += rng.uniform(*OFF_M) * rng.choice((-1.0, 1.0))
        wrong = replace(part, center=c)
    elif kind == "too_low":
        c, size = part.center.copy(), part.size.copy()
        i = _height_axis(part)
        if plan.kind == "close" or i is None:  # a handle rests on nothing: it is read lower, not shorter
            c[2] -= rng.uniform(*LOW_M)
        else:  # shorter, with its bottom where it is: the centre comes down by half of it
            d = min(rng.uniform(*LOW_M), SHORT_SHARE * float(size[i]))
            size[i] -= d
            c[2] -= 0.5 * d
        wrong = replace(part, center=c, size=size)
    elif kind == "wrong_axis":
        wrong = replace(part, longitudinal=part.binormal.copy(), binormal=part.longitudinal.copy(),
                        size=np.array([part.size[1], part.size[0], part.size[2]]))
    else:
        raise ValueError(f"unknown mistake kind {kind!r}")
    return replace(scene, parts=tuple(wrong if p is part else p for p in scene.parts))
