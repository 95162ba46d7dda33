"""A trained network and a support database together: "segment the drawer handle in this image".

``Segmenter.predict(rgb, "drawer handle")`` finds the part in the database (``retrieval.find_part``: normalised
tokens and synonyms, or a PartNotFound listing the nearest descriptions), takes a pool of its support pairs (at most
``pool``, spread over the part's sources, views and seeds), encodes them once and keeps their features, then per
query frame encodes the query, lets the network prune the pool to its N' supports (whose prepared correlation
keys are kept too, for the next frame that keeps the same ones) and returns the part's mask at the query's own
size. The query is resized to the network's square input (the database's image size) and the mask back.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rmdata.errors import ConfigError
from rmdata.segment.database import PartEntry, SupportDatabase, load_database
from rmdata.segment.defaults import DEFAULT_CHECKPOINT, DEFAULT_DATABASE
from rmdata.segment.retrieval import find_part

if TYPE_CHECKING:
    from rmdata.segment.network import Segm

PREPARED_CACHE = 64  # sets of prepared supports kept (a few MB); the cache starts over when full


@dataclass(frozen=True)
class _Supports:
    entry: PartEntry
    feats: list[Any]  # per layer (1, N, C, h, w)
    masks: Any  # (1, N, S, S) float


def spread(pairs: tuple, n: int) -> list[int]:
    """Indices of at most ``n`` of ``pairs``, evenly spaced over the list (the build writes a part's pairs task by
    task, view by view, seed by seed, so even spacing covers them all)."""
    if len(pairs) <= n:
        return list(range(len(pairs)))
    return sorted({int(round(i)) for i in np.linspace(0, len(pairs) - 1, n)})


class Segmenter:
    """The network (eval mode) over a support database; support features cached per part."""

    def __init__(self, model: Segm, db: SupportDatabase, *, pool: int = 16, n_keep: int | None = 5,
                 image_size: int = 256, strategy: str = "tokens") -> None:
        if pool < 1 or (n_keep is not None and n_keep < 1):
            raise ConfigError(f"pool and n_keep must be at least 1 (pool {pool}, n_keep {n_keep})")
        self.model, self.db, self.pool, self.n_keep = model.eval(), db, pool, n_keep
        self.image_size, self.strategy = int(image_size), strategy
        self._cache: dict[str, _Supports] = {}
        self._found: dict[str, PartEntry] = {}  # description asked -> the part retrieval found
        self._prepared: dict[tuple, Any] = {}  # (part, kept supports) -> the network's prepared supports

    @classmethod
    def load(cls, checkpoint: Path | str = DEFAULT_CHECKPOINT, database: Path | str = DEFAULT_DATABASE,
             **kwargs: Any) -> Segmenter:
        from rmdata.segment.checkpoint import load_checkpoint

        model, meta = load_checkpoint(checkpoint)
        size = meta.get("training", {}).get("image_size", [256, 256])
        kwargs.setdefault("image_size", int(size[0]))
        return cls(model, load_database(database), **kwargs)

    def _to_input(self, rgb: np.ndarray) -> Any:
        import cv2
        import torch

        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ConfigError(f"an RGB image must be (H, W, 3) uint8, not {rgb.shape} {rgb.dtype}")
        s = self.image_size
        if rgb.shape[:2] != (s, s):
            rgb = cv2.resize(rgb, (s, s), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float().div_(255.0)

    def supports(self, part: str) -> _Supports:
        """The part's support pool, encoded (cached by the entry found)."""
        import cv2
        import torch

        entry = self._found.get(part)
        if entry is None:  # retrieval ranks every part's names: once per description asked
            entry = self._found[part] = find_part(self.db, part, strategy=self.strategy)
        cached = self._cache.get(entry.description)
        if cached is not None:
            return cached
        s = self.image_size
        images, masks = [], []
        for i in spread(entry.pairs, self.pool):
            rgb, mask = entry.pairs[i].load()
            images.append(self._to_input(rgb))
            if mask.shape != (s, s):
                mask = cv2.resize(mask.astype(np.uint8), (s, s), interpolation=cv2.INTER_NEAREST).astype(bool)
            masks.append(torch.from_numpy(mask))
        with torch.inference_mode():
            feats = self.model.encode(torch.cat(images))
        cached = _Supports(entry, [f[None] for f in feats], torch.stack(masks)[None].float())
        self._cache[entry.description] = cached
        return cached

    def probabilities(self, rgb: np.ndarray, part: str) -> np.ndarray:
        """The part's probability per pixel, (H, W) float32 at ``rgb``'s size."""
        import cv2
        import torch

        sup = self.supports(part)
        with torch.inference_mode():
            x = self._to_input(rgb)
            qf = self.model.encode(x)
            sf, sm = sup.feats, sup.masks
            keep = None
            if self.n_keep is not None and sm.shape[1] > self.n_keep:
                keep = self.model.prune(qf, sf, self.n_keep)[0]
            # The supports' half of the correlation depends only on which supports are kept: frames of one scene
            # mostly keep the same ones, and reusing it saves a fifth of a frame's time.
            key = (sup.entry.description, None if keep is None else tuple(keep.tolist()))
            prepared = self._prepared.get(key)
            if prepared is None:
                if keep is not None:
                    sf, sm = [f[:, keep] for f in sf], sm[:, keep]
                if len(self._prepared) >= PREPARED_CACHE:
                    self._prepared.clear()
                prepared = self._prepared[key] = self.model.prepare_supports(sf, sm)
            logits = self.model.forward_prepared(qf, prepared, x)
            # softmax over two classes, for the part: the sigmoid of the logits' difference (one map, not two)
            prob = torch.sigmoid(logits[0, 1] - logits[0, 0]).numpy().astype(np.float32, copy=False)
        h, w = rgb.shape[:2]
        return prob if prob.shape == (h, w) else cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR)

    def predict(self, rgb: np.ndarray, part: str, threshold: float = 0.5) -> np.ndarray:
        """The part's mask, (H, W) bool at ``rgb``'s size."""
        return self.probabilities(rgb, part) > threshold


__all__ = ["DEFAULT_CHECKPOINT", "DEFAULT_DATABASE", "Segmenter", "spread"]
