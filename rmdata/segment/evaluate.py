"""``rmdata segment eval``: the segmenter on the held-out query scenes of a database (its queries.json), the way the
few-shot segmentation literature scores it, plus what a wrong mask costs the scene table.

The queries are rendered afresh: each listed (task, view, seed) is reset in its simulator at the database's image
size, and every listed part covering at least ``min_pixels`` pixels is one query, its ground truth the simulator's
own mask. Query seeds are never support seeds (``rmdata.segment.build``), and parts in ``held_out_parts`` were never
trained on, so the two rows measure seen parts in unseen scenes and unseen parts.

- mIoU: per part, the intersection over the union summed over all its queries; the mean over parts (seen parts and
  held-out parts separately);
- FB-IoU: the mean of the foreground IoU and the background IoU, summed over every query of the row;
- the scene table: the part's box from the predicted mask and from the true one, both as ``rmdata scene`` builds it
  from a real camera (``rgbd.scene_from_rgbd``: the mask's pixels cleaned by depth, back-projected, the simulators'
  fit ``rmdata.scene.fit.part_from_points``), so that the difference is the segmenter's; the centres' distance and, for
  elongated parts (the simulator's exact box and the true mask's box both at least ``ELONGATED`` times as long as
  wide), the longitudinal axes' angle (sign-free), per query where both masks give a box.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rmdata.errors import ConfigError
from rmdata.records import Part
from rmdata.segment.segmenter import Segmenter
from rmdata.segment.train import read_queries

# length / width from which a part's longitudinal axis is defined and counts in the axis error: rmdata.scene.fit holds
# extents within 15 % symmetry-equivalent
ELONGATED = 1.15


@dataclass(frozen=True)
class QueryFrame:
    """One rendered held-out scene: the camera frame and every listed part's true mask in it."""

    task: str
    view: str
    seed: int
    rgb: np.ndarray
    depth: np.ndarray
    intrinsic: np.ndarray
    extrinsic: np.ndarray
    masks: dict[str, np.ndarray]
    exact: dict[str, Part] = field(default_factory=dict)  # the simulator's exact boxes (meshes), where it has them


def render_queries(database: Path | str, *, per_view: int | None = None, tasks: tuple[str, ...] = (),
                   progress: bool = True) -> list[QueryFrame]:
    """The held-out scenes of ``database`` rendered (at most ``per_view`` seeds per task and view; only ``tasks``
    when given). One simulator per (task, view), closed after its seeds."""
    from rmdata.sim.tasks import get_task

    queries = read_queries(database)
    size = int(queries.get("image_size", 256))
    plan: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for q in queries["queries"]:
        if tasks and q["task"] not in tasks:
            continue
        if per_view is None or len(plan[(q["task"], q["view"])]) < per_view:
            plan[(q["task"], q["view"])].append(q)
    frames = []
    for (task, view), items in plan.items():
        t = time.perf_counter()
        sim = get_task(task).make(image_size=size, scene_source="points", view=view)
        try:
            for q in items:
                obs = sim.reset(int(q["seed"]))
                masks = {name: m for name, m in sim.part_masks(obs).items() if name in q["parts"]}
                exact = {p.name: p for p in sim.scene_with_truth(obs)[1].parts} \
                    if hasattr(sim, "scene_with_truth") else {}
                frames.append(QueryFrame(task, view, int(q["seed"]), obs.rgb, obs.depth, obs.intrinsic,
                                         obs.extrinsic, masks, exact))
        finally:
            sim.close()
        if progress:
            print(f"rendered {task} view {view}: {len(items)} scenes ({time.perf_counter() - t:.1f} s)",
                  file=sys.stderr, flush=True)
    return frames


@dataclass
class PartScore:
    part: str
    held_out: bool
    queries: int = 0
    inter: int = 0
    union: int = 0
    axis_deg: list[float] = field(default_factory=list)
    centre_m: list[float] = field(default_factory=list)
    # the true mask's box against the simulator's exact one: what the cleaning and the fit cost, with no segmenter
    truth_axis_deg: list[float] = field(default_factory=list)
    truth_centre_m: list[float] = field(default_factory=list)

    @property
    def iou(self) -> float:
        return self.inter / self.union if self.union else 0.0


@dataclass
class EvalReport:
    parts: dict[str, PartScore]
    fb: dict[bool, list[int]]  # held_out -> [fg inter, fg union, bg inter, bg union]
    seconds_per_query: float
    examples: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)

    def miou(self, held_out: bool) -> float | None:
        rows = [p.iou for p in self.parts.values() if p.held_out == held_out and p.queries]
        return float(np.mean(rows)) if rows else None

    def fb_iou(self, held_out: bool) -> float | None:
        fi, fu, bi, bu = self.fb[held_out]
        return 0.5 * (fi / fu + bi / bu) if fu and bu else None

    def axis(self, held_out: bool, truth: bool = False) -> tuple[float | None, float | None, int]:
        """(mean longitudinal-axis error in degrees over elongated parts, mean centre error in metres, queries whose
        centre was measured): predicted against true masks' boxes, or with ``truth`` true masks' boxes against the
        simulator's exact ones."""
        rows = [p for p in self.parts.values() if p.held_out == held_out]
        deg = [d for p in rows for d in (p.truth_axis_deg if truth else p.axis_deg)]
        cen = [c for p in rows for c in (p.truth_centre_m if truth else p.centre_m)]
        return (float(np.mean(deg)) if deg else None, float(np.mean(cen)) if cen else None, len(cen))

    def table(self) -> str:
        def f(v: float | None, fmt: str = "{:.3f}") -> str:
            return "-" if v is None else fmt.format(v)

        lines = ["| parts | queries | mIoU | FB-IoU | axis error (deg) | centre error (cm) |",
                 "|---|---|---|---|---|---|"]
        for held, name in ((False, "seen parts, held-out scenes"), (True, "held-out parts")):
            n = sum(p.queries for p in self.parts.values() if p.held_out == held)
            deg, cen, _ = self.axis(held)
            lines.append(f"| {name} | {n} | {f(self.miou(held))} | {f(self.fb_iou(held))} | {f(deg, '{:.1f}')} | "
                         f"{f(None if cen is None else cen * 100, '{:.2f}')} |")
        deg, cen, n = self.axis(False, truth=True)
        if n:
            lines += ["", f"true masks' boxes against the simulators' exact boxes, seen parts ({n} queries): axis "
                          f"{f(deg, '{:.1f}')} deg, centre {f(None if cen is None else cen * 100, '{:.2f}')} cm"]

        def mean(v: list[float], scale: float, fmt: str) -> str:
            return fmt.format(scale * float(np.mean(v))) if v else "-"

        lines += ["", "| part | held out | queries | IoU | axis error (deg) | centre error (cm) |",
                  "|---|---|---|---|---|---|"]
        for p in sorted(self.parts.values(), key=lambda p: (p.held_out, p.part)):
            lines.append(f"| {p.part} | {'yes' if p.held_out else 'no'} | {p.queries} | {p.iou:.3f} | "
                         f"{mean(p.axis_deg, 1.0, '{:.1f}')} | {mean(p.centre_m, 100.0, '{:.2f}')} |")
        return "\n".join(lines)


def _box(name: str, frame: QueryFrame, mask: np.ndarray):
    """The part's box from a mask the way ``rmdata scene`` builds it from a real camera: the mask's edges eroded and
    its stray pixels (background a predicted mask took in) dropped by the depth rules, then the simulators' fit.
    Predicted and true masks go through the same path, so their difference is the segmenter's alone."""
    from rmdata.segment.rgbd import RgbdFrame, scene_from_rgbd

    rgbd = RgbdFrame(frame.rgb, frame.depth, frame.intrinsic, frame.extrinsic, camera=frame.view)
    parts = scene_from_rgbd(rgbd, {name: mask}).scene.parts
    return parts[0] if parts else None


def evaluate(segmenter: Segmenter, frames: list[QueryFrame], held_out: tuple[str, ...], *, min_pixels: int = 64,
             examples: int = 8) -> EvalReport:
    """Score ``segmenter`` on ``frames`` (module doc); keeps ``examples`` (part, rgb, predicted, true) for a grid."""
    from rmdata.scene.pose import direction_angle_deg

    parts: dict[str, PartScore] = {}
    fb = {False: [0, 0, 0, 0], True: [0, 0, 0, 0]}
    kept: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
    n, elapsed = 0, 0.0
    for frame in frames:
        for name, truth in frame.masks.items():
            if int(truth.sum()) < min_pixels or segmenter.db.get(name) is None:
                continue
            segmenter.supports(name)  # the part's support features, once, off the per-query clock
            t = time.perf_counter()
            pred = segmenter.predict(frame.rgb, name)
            elapsed += time.perf_counter() - t
            n += 1
            held = name in held_out
            score = parts.setdefault(name, PartScore(name, held))
            inter, union = int((pred & truth).sum()), int((pred | truth).sum())
            score.queries += 1
            score.inter += inter
            score.union += union
            # The background's intersection and union follow from the part's: not-union and not-intersection.
            acc = fb[held]
            acc[0] += inter
            acc[1] += union
            acc[2] += pred.size - union
            acc[3] += pred.size - inter
            got, want = _box(name, frame, pred), _box(name, frame, truth)
            exact = frame.exact.get(name)
            if want is not None and exact is not None:
                score.truth_centre_m.append(float(np.linalg.norm(want.center - exact.center)))
                if exact.size[0] >= ELONGATED * exact.size[1]:
                    score.truth_axis_deg.append(direction_angle_deg(want.longitudinal, exact.longitudinal,
                                                                    signed=False))
            if got is not None and want is not None:
                score.centre_m.append(float(np.linalg.norm(got.center - want.center)))
                # The longitudinal axis is only defined on an elongated part (a ball's or a cube's is any
                # direction): the exact box must be elongated (a partly seen cube's points can read long), and so
                # must the true mask's box, the reference (where its extents tie, rmdata.scene.fit calls the axes
                # equivalent and which one is "longitudinal" is arbitrary).
                shape = frame.exact.get(name, want)
                if all(box.size[0] >= ELONGATED * box.size[1] for box in (shape, want)):
                    score.axis_deg.append(direction_angle_deg(got.longitudinal, want.longitudinal, signed=False))
            if len(kept) < examples and name not in {k[0] for k in kept}:
                kept.append((name, frame.rgb, pred, truth))
    if not n:
        raise ConfigError("no query to score: none of the rendered parts is in the database or large enough")
    return EvalReport(parts, fb, elapsed / n, kept)


def grid_png(report: EvalReport, path: Path | str) -> Path:
    """A PNG grid, one row per example: the query, the predicted mask over it (red), the true mask over it (green)."""
    import cv2

    rows = []
    for name, rgb, pred, truth in report.examples:
        over = []
        for mask, colour in ((pred, (255, 40, 40)), (truth, (40, 220, 40))):
            tint = rgb.copy()
            tint[mask] = (0.45 * tint[mask] + 0.55 * np.array(colour)).astype(np.uint8)
            over.append(tint)
        row = np.concatenate([rgb, *over], axis=1)
        cv2.putText(row, name, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    if not rows:
        raise ConfigError("no example to draw")
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    path = Path(path)
    ok, buf = cv2.imencode(".png", np.concatenate(rows, axis=0)[..., ::-1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    path.write_bytes(buf.tobytes())
    return path


__all__ = ["EvalReport", "PartScore", "QueryFrame", "evaluate", "grid_png", "render_queries"]
