"""The support-query part segmenter ``Segm(I_q; {(I_s, M_s)})`` of the paper (Sec. 3.4, appendix "Details of
Support-Query Matching-Based Object Part Segmentation"): given a query image and N support images with their part
masks, the logits (background, part) of that part in the query.

The steps, in the appendix's words and symbols:

1. A shared, frozen backbone (``backbones.make_backbone``) gives per-layer features of the query and of every
   support. Neighbouring layers of one resolution are *grouped*: their maps are concatenated along channels, giving
   x_q^l and X_s^l for the levels l = 1 (stride 4), 2 (8), 3 (16), 4 (32).
2. *Support image pruning* keeps the N' supports S' whose mean features contribute most to the query's mean feature:
   theta(X_S') = sum_i f(mean X_S'_i) . f(mean x_q), averaged over the correlated levels. theta is a sum over the
   kept supports, so the best subset of size N' is simply the N' supports with the largest single scores.
3. *Symmetric correlation* per level l in {2, 3, 4} (strides 8, 16, 32, as DCAMA attends):
   A^l = softmax(f(x_q) f(X_S')^T / d) over the tokens of all kept supports together, f(x) = f1(x) f2(x) / ||f2(x)||,
   with the same f for query and supports (hence symmetric). Column block i of A^l is support i's slice
   [head_i:tail_i]; the coarse mask C^l = A^l M^l = sum_i A_i^l M_i^l, M^l the support masks area-resized to the
   level (the part's share of each cell).
4. The *top-down refiner*: F^4 = conv(C^4), F^{l-1} = conv(concat[Upsample(F^l), C^{l-1}]) down to F^2 (stride 8),
   then F^1 = conv(concat[Upsample(F^2), x_q^1, AvgPool(X_S'^1)]) at stride 4; rmdata adds one image-guided step,
   F^0 = conv(concat[Upsample(F^1), AvgPool_2(I_q)]) at stride 2, then a 1x1 classifier to two logits and a
   bilinear upsampling to the query's size. The stride-2 step sees the query's own colour edges: at stride 4 a
   mask's border is blurred over 4 px, which costs thin parts (handles, rims) much of their IoU and lets a mask
   spill over onto the surface beside a part, which moves its box.

The split ``encode`` / ``prune`` / ``forward_features`` lets a caller encode the supports of a part once and run
only the query's encode and ``forward_features`` (its features and the query image, which the last step sees) per
frame, and lets training cache a frozen backbone's features; ``prepare_supports`` / ``forward_prepared`` also keep the
supports' half of the correlation across frames. With the frozen, pretrained lite0 a 256x256 frame against 5 cached
supports takes ~40 ms on one core of the machine it was first measured on (~15 ms of it the encoder, ~6 ms the
stride-8 attention, ~2 ms the stride-2 step), and 62-73 ms on an AMD EPYC core with AVX2 only (~24 ms the encoder,
~16 ms the stride-8 attention). Everything trainable sits in ``Segm.head`` (``head_state_dict``: 0.3 MB for lite0,
1.5 MB for Swin-B, 3.8 MB for the ResNets).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rmdata.errors import ConfigError
from rmdata.segment.backbones import N_GROUPS, Backbone, group_slices, make_backbone

DIM = 32  # channels of f per level (split over the heads); the paper's d is the per-head share
HEADS = (1, 4, 4)  # attention heads at strides 8, 16, 32; one at stride 8, where one softmax costs ~7 ms on a core
HIDDEN = 16  # channels of the refiner
# The attention starts as a cosine-similarity softmax at this temperature (see Correlation.__init__).
INIT_TEMPERATURE = 10.0


def _conv_block(cin: int, cout: int) -> nn.Sequential:
    """3x3 conv, GroupNorm, ReLU: DCAMA's building block (GroupNorm, since training batches are small)."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.GroupNorm(math.gcd(4, cout), cout), nn.ReLU(inplace=True)
    )


class Correlation(nn.Module):
    """The symmetric correlation of one level: f = f1 * f2 / ||f2|| (per head), one f for query and supports.

    The paper writes f1(x) f2(x) / ||f2(x)||; we read the product as element-wise (a learnt length per channel
    times a unit direction), which contains the scalar-gain reading as the case of equal rows of f1. f1 and f2 are
    one linear map of the level's concatenated layers, applied as the sum of its column blocks times each layer:
    the same function without copying the cached support maps into one tensor every frame.
    """

    def __init__(self, layer_channels: Sequence[int], dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ConfigError(f"the correlation's dim {dim} must be a multiple of its heads {heads}")
        self.heads, self.head_dim = heads, dim // heads
        self.layer_channels = tuple(layer_channels)
        self.proj = nn.Linear(sum(layer_channels), 2 * dim)  # [f1 | f2] of the concatenated layers
        # With f1 ~ c and f2 normalised, f(x_q) . f(x_s) / d ~ (c^2 / d) cos: the bias c = sqrt(T d) makes the
        # untrained attention a cosine softmax at temperature T. PyTorch's default init instead gives logits of
        # ~0.01, a uniform attention whose coarse mask is the support's mean mask everywhere, for any query.
        with torch.no_grad():
            self.proj.bias[:dim].fill_(math.sqrt(INIT_TEMPERATURE * self.head_dim))

    def embed(self, maps: Sequence[Tensor], scales: Sequence[Tensor] | None = None) -> Tensor:
        """The level's layers, each (..., C_i, T) (a flattened NCHW map) -> f, (..., heads, T, head_dim).

        Each layer enters divided by its map's RMS (``scales``, by default of ``maps`` themselves): see ``_rms``.
        """
        if scales is None:
            scales = [_rms(x) for x in maps]
        blocks = self.proj.weight.split(self.layer_channels, dim=1)
        # Token-major products (x^T W^T): the GEMM reads the NCHW maps transposed, without a copy. The scale is
        # applied to the small product rather than to the maps.
        out = self.proj.bias + sum(
            (x.transpose(-1, -2) @ w.T) / r for w, x, r in zip(blocks, maps, scales, strict=True)
        )
        f1, f2 = out.unflatten(-1, (2, self.heads, self.head_dim)).unbind(-3)
        return (f1 * F.normalize(f2, dim=-1)).transpose(-3, -2)

    def keys(self, supports: Sequence[Tensor], masks: Tensor) -> tuple[Tensor, Tensor]:
        """The support side, once per support set: f(X_S') (B, heads, N Ts, d) and M (B, 1, N Ts, 1), from the
        supports' layers (B, N, C_i, Ts) and masks (B, N, Ts); support i's tokens are the i-th block of N Ts."""
        b, n, ts = masks.shape
        fs = self.embed(supports).transpose(1, 2).reshape(b, self.heads, n * ts, self.head_dim)
        return fs, masks.reshape(b, 1, n * ts, 1)

    def forward(self, query: Sequence[Tensor], keys: Tensor, masks: Tensor) -> Tensor:
        """Coarse masks C = A M, (B, heads, Tq), from the query's layers (B, C_i, Tq) and what ``keys`` gave."""
        fq = self.embed(query) / self.head_dim  # the softmax's 1/d, on the small side of the product
        # One softmax over the tokens of all kept supports (the paper's [head_i:tail_i] column slices), so that
        # A M sums each support's share of the attention times its mask.
        if torch.is_grad_enabled():
            return (torch.softmax(fq @ keys.transpose(-1, -2), dim=-1) @ masks).squeeze(-1)
        return _attend_inference(fq, keys, masks)


def _rms(x: Tensor) -> Tensor:
    """The root mean square of each map (..., C, T) over its channels and positions, (..., 1, 1).

    The correlation and the refiner see every layer divided by it: backbone layers differ in scale by orders of
    magnitude, and more so untrained (a random ResNet-101's stride-32 maps reach RMS ~1e4, a random lite0's ~1e-7),
    which would saturate or flatten the attention. HSNet's cosine correlation is scale-free for the same reason;
    one scalar per map keeps the tokens' relative lengths.
    """
    n = x.shape[-2] * x.shape[-1]
    return (torch.linalg.vector_norm(x, dim=(-2, -1), keepdim=True) / math.sqrt(n)).clamp_min(1e-12)


_LOG2E = 1.0 / math.log(2.0)


def _attend_inference(fq: Tensor, fs: Tensor, m: Tensor, rows: int = 64) -> Tensor:
    """softmax(fq fs^T) m without autograd, by blocks of query rows (64: a block of exp()s, 1.3 MB at stride 8, stays
    in a 1 MB L2 cache between its exp() and its product, better than 256 rows on an AMD EPYC core).

    At 256x256 with 5 supports the logits are 1024 x 5120 floats (21 MB); a fresh tensor that large costs page
    faults on every call (blocks are reused by the allocator). The softmax is exp() in place, its numerator the
    product with m and its denominator the row sums (no max pass, no division of the whole block: ~1.3 ms less than
    torch.softmax at stride 8). That needs the logits bounded: |logit| <= max|fq| max|fs|,
    half the cheap bound ``spread``. Below 80 every exp() lies within e^+-40, normal floats without overflow. Above
    it, each row is shifted by its maximum and clamped at -80 first (e^-80 ~ 2e-35 is a normal float, and no weight
    that matters), because x86 handles the subnormal floats of exp() below ~-87 several times slower. An untrained
    head's spread is ~20.

    The exponentials are powers of 2 of logits in base 2 (the query side times log2(e), on the small side of the
    product): exp2() takes about half of exp()'s time on AVX2 (0.18 against 0.34 ms for a 64 x 5120 block), and
    e^x = 2^(x log2 e), so the weights are the same within float rounding.
    """
    spread = 2 * fq.norm(dim=-1).amax() * fs.norm(dim=-1).amax()
    safe = bool(spread < 80.0)
    fq = fq * _LOG2E
    fs_t = fs.transpose(-1, -2)
    weights = m[..., 0]  # (B, 1, N Ts): one mask for all heads
    out = []
    for i in range(0, fq.shape[-2], rows):
        logits = fq[..., i : i + rows, :] @ fs_t
        if not safe:
            logits.sub_(logits.amax(dim=-1, keepdim=True)).clamp_(min=-80.0 * _LOG2E)
        e = logits.exp2_()
        b, h, r, t = e.shape
        # Numerator and denominator as a matrix-vector product and a row sum: a product with the two columns
        # [m, 1] takes a general matrix product's path, ~5 times slower for that shape (7.3 against 1.5 ms at
        # stride 8 on an AMD EPYC core).
        num = torch.stack([e[k].reshape(h * r, t) @ weights[k, 0] for k in range(b)]).reshape(b, h, r)
        out.append(num / e.sum(dim=-1))
    return torch.cat(out, dim=-1)


@dataclass(frozen=True)
class PreparedSupports:
    """The support half of ``Segm``'s forward pass for one set of kept supports: compute it once
    (``Segm.prepare_supports``) and segment any number of query frames with it (``Segm.forward_prepared``)."""

    keys: list[Tensor]  # per correlated level: f(X_S'^l), (B, heads, N' h w, d)
    masks: list[Tensor]  # per correlated level: M^l, (B, 1, N' h w, 1)
    low: Tensor  # the reduced AvgPool(X_S'^1) of the refiner's last step, (B, hidden, h1, w1)


class SegmHead(nn.Module):
    """Everything of ``Segm`` that trains: the correlations of the three levels and the top-down refiner.

    It takes each level as the list of its layers (a group): maps (B, C_i, h, w) of the query, (B, N, C_i, h, w)
    of the supports.
    """

    def __init__(self, groups: Sequence[Sequence[int]], *, dim: int, heads: Sequence[int], hidden: int) -> None:
        super().__init__()
        low, *levels = groups
        if len(heads) != len(levels) or min(heads) < 1:
            raise ConfigError(f"heads needs one entry (>= 1) per correlated level ({len(levels)}), got {tuple(heads)}")
        self.corr = nn.ModuleList(Correlation(c, dim, h) for c, h in zip(levels, heads, strict=True))
        self.top = _conv_block(heads[-1], hidden)
        # fuse[i] refines correlated level i with the upsampled result of the level above it.
        self.fuse = nn.ModuleList(_conv_block(hidden + h, hidden) for h in heads[:-1])
        # 1x1 reductions before the stride-4 step: its 3x3 conv would otherwise see 2 x C^1 channels at the
        # largest resolution (2 x 48 for lite0, 2 x 768 for ResNet).
        self.reduce_query = nn.Conv2d(sum(low), hidden, 1)
        self.reduce_support = nn.Conv2d(sum(low), hidden, 1)
        self.last = _conv_block(3 * hidden, hidden)
        self.fine = _conv_block(hidden + 3, hidden)  # the image-guided stride-2 step
        self.classify = nn.Conv2d(hidden, 2, 1)

    def support_scores(self, query: list[list[Tensor]], supports: list[list[Tensor]]) -> Tensor:
        """theta per support, (B, N): f(mean support feature) . f(mean query feature), averaged over the levels."""
        total = 0.0
        for corr, q, s in zip(self.corr, query[1:], supports[1:], strict=True):
            fq = corr.embed(*_means(q))  # (B, heads, 1, d)
            fs = corr.embed(*_means(s))  # (B, N, heads, 1, d)
            total = total + (fs * fq[:, None]).sum(dim=(-3, -2, -1))
        return total / len(self.corr)

    def prepare(self, supports: list[list[Tensor]], masks: Tensor) -> PreparedSupports:
        """The support half of the forward pass, from the kept supports' grouped maps and masks (B, N', H, W)."""
        keys, level_masks = [], []
        m = masks
        for corr, s in zip(self.corr, supports[1:], strict=True):
            # M^l, the part's share of each cell. Resized from the level below (area of area is area where the
            # strides divide, as they do here), since resizing the full masks three times costs ~1 ms.
            m = F.interpolate(m, size=s[0].shape[-2:], mode="area")
            k, v = corr.keys([x.flatten(-2) for x in s], m.flatten(-2))
            keys.append(k)
            level_masks.append(v)
        # AvgPool(X_S'^1): the mean over the kept supports, as DCAMA pools its shots (by max) for this skip. Each
        # map is divided by its RMS first, as the correlation sees them.
        low = torch.cat([(x / _rms(x.flatten(-2))[..., None]).mean(dim=1) for x in supports[0]], dim=1)
        return PreparedSupports(keys, level_masks, self.reduce_support(low))

    def forward(self, query: list[list[Tensor]], prepared: PreparedSupports, image: Tensor) -> Tensor:
        """Logits (B, 2, H, W) from the query's grouped maps, the prepared supports and the query image
        (B, 3, H, W) in [0, 1]."""
        coarse = []
        for corr, q, k, v in zip(self.corr, query[1:], prepared.keys, prepared.masks, strict=True):
            out = corr([x.flatten(-2) for x in q], k, v)
            coarse.append(out.unflatten(-1, q[0].shape[-2:]))  # C^l: (B, heads, h, w)
        x = self.top(coarse[-1])
        for fuse, c in zip(reversed(self.fuse), reversed(coarse[:-1]), strict=True):
            x = fuse(torch.cat([_resize(x, c.shape[-2:]), c], dim=1))
        q_low = torch.cat([x / _rms(x.flatten(-2))[..., None] for x in query[0]], dim=1)
        low = torch.cat([self.reduce_query(q_low), _resize(prepared.low, q_low.shape[-2:])], dim=1)
        x = self.last(torch.cat([_resize(x, low.shape[-2:]), low], dim=1))
        # Centred and scaled to about unit spread, as the normalised feature maps beside it.
        guide = (_pool2(image) - 0.5) * 4.0
        # channels_last: oneDNN's 3x3 convolution at this size runs ~2x faster in it on CPU (1.7 -> 0.7 ms)
        fine_in = torch.cat([_resize(x, guide.shape[-2:]), guide], dim=1).contiguous(memory_format=torch.channels_last)
        x = self.fine(fine_in)
        # Back to the plain layout before the bilinear resize, which is ~4x slower on channels_last maps on CPU
        # (0.96 against 0.26 ms for 2 x 128 x 128 -> 256 x 256); the two logit maps are small to convert.
        return _resize(self.classify(x).contiguous(), image.shape[-2:])


def _means(maps: Sequence[Tensor]) -> tuple[list[Tensor], list[Tensor]]:
    """Maps (..., C, h, w) -> their mean features (..., C, 1) and the maps' own scales, for ``Correlation.embed``."""
    flat = [x.flatten(-2) for x in maps]
    return [x.mean(dim=-1, keepdim=True) for x in flat], [_rms(x) for x in flat]


def _pool2(x: Tensor) -> Tensor:
    """F.avg_pool2d(x, 2) (odd rows and columns dropped, as it does) as four strided sums: avg_pool2d's CPU kernel
    takes ~3x longer on a 3-channel image (0.45 against 0.14 ms at 256 x 256); equal within float rounding."""
    h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
    return (x[..., 0:h:2, 0:w:2] + x[..., 1:h:2, 0:w:2] + x[..., 0:h:2, 1:w:2] + x[..., 1:h:2, 1:w:2]) * 0.25


def _resize(x: Tensor, size: Sequence[int]) -> Tensor:
    return x if tuple(x.shape[-2:]) == tuple(size) else F.interpolate(x, size=tuple(size), mode="bilinear")


def _check_masks(masks: Tensor, batch_and_n: tuple[int, ...]) -> None:
    if masks.dim() != 4 or tuple(masks.shape[:2]) != batch_and_n:
        raise ConfigError(f"support_masks must be (B, N, H, W) for (B, N) = {batch_and_n} supports, got shape "
                          f"{tuple(masks.shape)}")


def _check_query(query: Tensor, batch: int) -> None:
    if query.dim() != 4 or query.shape[:2] != (batch, 3):
        raise ConfigError(f"the query image must be (B, 3, H, W) with B = {batch}, as its features; got shape "
                          f"{tuple(query.shape)}")


def _take(x: Tensor, index: Tensor) -> Tensor:
    """x (B, N, ...) -> (B, k, ...): per batch item the supports ``index`` (B, k) names."""
    return x[torch.arange(x.shape[0], device=x.device)[:, None], index]


class Segm(nn.Module):
    """The part segmenter: a backbone (frozen by default, as DCAMA and HSNet train) and ``head``, what trains.

    Feature layout: ``encode`` returns the backbone's per-layer maps, (B, C_i, h_i, w_i), shallow to deep
    (``backbone.layers`` says each one's channels, stride and group). ``forward_features`` takes the query's maps
    in that layout and the supports' as (B, N, C_i, h_i, w_i): the same list with the N supports of each query
    stacked in dim 1, i.e. ``encode(supports.flatten(0, 1))`` with each map unflattened to (B, N). Query and
    supports may differ in size. A new Segm is in training mode, PyTorch's convention: ``.eval()`` it to infer.
    """

    def __init__(
        self,
        backbone: str = "efficientnet-lite0",
        *,
        pretrained: bool | None = None,
        weights: Path | str | None = None,
        n_keep: int | None = None,
        freeze_backbone: bool = True,
        dim: int = DIM,
        heads: Sequence[int] = HEADS,
        hidden: int = HIDDEN,
    ) -> None:
        super().__init__()
        if n_keep is not None and n_keep < 1:
            raise ConfigError(f"n_keep (the supports kept by pruning) must be at least 1 or None, got {n_keep}")
        self._config = {
            "backbone": backbone, "pretrained": pretrained, "weights": None if weights is None else str(weights),
            "n_keep": n_keep, "freeze_backbone": freeze_backbone, "dim": dim, "heads": [int(h) for h in heads],
            "hidden": hidden,
        }  # fmt: skip
        self.backbone: Backbone = make_backbone(backbone, pretrained=pretrained, weights=weights)
        self.n_keep = n_keep
        self.freeze_backbone = freeze_backbone
        self._slices = group_slices(self.backbone.groups)
        if len(self._slices) != N_GROUPS:
            raise ConfigError(f"backbone {backbone} has {len(self._slices)} groups; Segm needs {N_GROUPS}")
        channels = self.backbone.channels
        self.head = SegmHead([channels[s] for s in self._slices], dim=dim, heads=heads, hidden=hidden)
        if freeze_backbone:
            self.backbone.freeze()
        self.train()  # PyTorch's convention for a new module; the frozen backbone stays in eval mode

    def train(self, mode: bool = True) -> Segm:
        """As ``nn.Module.train``, but a frozen backbone stays in eval mode (its BatchNorm statistics and dropout
        are the pretrained ones)."""
        super().train(mode)
        if self.freeze_backbone:
            self.backbone.eval()
        return self

    def config(self) -> dict:
        """The constructor's arguments (JSON-safe): ``Segm(**seg.config())`` rebuilds the same network."""
        return dict(self._config, heads=list(self._config["heads"]))

    def head_state_dict(self) -> dict[str, Tensor]:
        """The trainable, non-backbone tensors (contiguous, unshared: ready for ``safetensors.torch.save_file``)."""
        return {k: v.detach().clone().contiguous() for k, v in self.head.state_dict().items()}

    def load_head_state_dict(self, state_dict: dict[str, Tensor]) -> None:
        """Load what ``head_state_dict`` gave; a checkpoint of another configuration is refused."""
        own = self.head.state_dict()
        missing = [k for k in own if k not in state_dict]
        unexpected = [k for k in state_dict if k not in own]
        wrong = [k for k in own if k in state_dict and tuple(state_dict[k].shape) != tuple(own[k].shape)]
        if missing or unexpected or wrong:
            problems = [f"{len(x)} {what} (e.g. {x[0]})" for x, what in
                        ((missing, "missing"), (unexpected, "unexpected"), (wrong, "of another shape")) if x]
            raise ConfigError(
                f"the head checkpoint does not fit this Segm ({', '.join(problems)}); build the Segm with the "
                f"config the checkpoint was trained with (this one: {self.config()})"
            )
        self.head.load_state_dict(state_dict)

    def encode(self, images: Tensor) -> list[Tensor]:
        """(B, 3, H, W) float RGB in [0, 1] -> the backbone's per-layer maps (no autograd graph when frozen)."""
        with torch.no_grad() if self.freeze_backbone else nullcontext():
            return self.backbone(images)

    def _group(self, feats: Sequence[Tensor]) -> list[list[Tensor]]:
        """Per-layer maps -> one list per level: the level's neighbouring layers (aggregated by the head)."""
        if len(feats) != len(self.backbone.layers):
            raise ConfigError(f"expected {len(self.backbone.layers)} feature maps of {self._config['backbone']}, "
                              f"got {len(feats)}: pass what Segm.encode returns")
        return [list(feats[s]) for s in self._slices]

    def prune(self, query_feats: Sequence[Tensor], support_feats: Sequence[Tensor], n_keep: int) -> Tensor:
        """Support image pruning: indices (B, n_keep) of the supports with the largest theta, best first.

        ``query_feats`` as from ``encode``, ``support_feats`` per layer (B, N, C, h, w). Keeps all N (in order)
        when ``n_keep >= N``.
        """
        b, n = support_feats[0].shape[:2]
        if n_keep >= n:
            return torch.arange(n, device=support_feats[0].device).expand(b, n)
        with torch.no_grad():  # a choice, not a function to learn through: the correlation trains f
            scores = self.head.support_scores(self._group(query_feats), self._group(support_feats))
        return scores.topk(n_keep, dim=1).indices

    def prepare_supports(self, support_feats: Sequence[Tensor], support_masks: Tensor) -> PreparedSupports:
        """The support half of ``forward_features`` (no pruning here), to reuse for many queries: per frame,
        ``forward_prepared(encode(frame), prepared, frame)`` then skips the supports' projections (~5 ms a frame).

        ``support_feats`` per layer (B, N, C_i, h_i, w_i); ``support_masks`` (B, N, H, W) bool or float in [0, 1],
        at any resolution (usually the supports' own). The result holds autograd graphs when gradients are on.
        """
        _check_masks(support_masks, tuple(support_feats[0].shape[:2]))
        return self.head.prepare(self._group(support_feats), support_masks.to(support_feats[0].dtype))

    def forward_prepared(self, query_feats: Sequence[Tensor], prepared: PreparedSupports, query: Tensor) -> Tensor:
        """Logits (B, 2, H, W), channel 0 background, 1 the part, from the query's maps (``encode(query)``),
        ``prepare_supports``' result and the query image itself (B, 3, H, W), which the last step sees."""
        _check_query(query, len(query_feats[0]))
        return self.head(self._group(query_feats), prepared, query)

    def forward_features(
        self,
        query_feats: Sequence[Tensor],
        support_feats: Sequence[Tensor],
        support_masks: Tensor,
        query: Tensor,
    ) -> Tensor:
        """Logits (B, 2, H, W), channel 0 background, 1 the part, from cached backbone features and the query
        image (no pruning here): ``forward_prepared(query_feats, prepare_supports(support_feats, support_masks),
        query)``."""
        return self.forward_prepared(query_feats, self.prepare_supports(support_feats, support_masks), query)

    def forward(self, query: Tensor, supports: Tensor, support_masks: Tensor) -> Tensor:
        """query (B, 3, H, W), supports (B, N, 3, H, W), support_masks (B, N, H, W) -> logits (B, 2, H, W)."""
        if supports.dim() != 5 or query.dim() != 4 or supports.shape[0] != query.shape[0]:
            raise ConfigError(f"expected query (B, 3, H, W) and supports (B, N, 3, H, W), got "
                              f"{tuple(query.shape)} and {tuple(supports.shape)}")
        b, n = supports.shape[:2]
        _check_masks(support_masks, (b, n))
        query_feats = self.encode(query)
        support_feats = [f.unflatten(0, (b, n)) for f in self.encode(supports.flatten(0, 1))]
        if self.n_keep is not None and n > self.n_keep:
            keep = self.prune(query_feats, support_feats, self.n_keep)
            support_feats = [_take(f, keep) for f in support_feats]
            support_masks = _take(support_masks, keep)
        return self.forward_features(query_feats, support_feats, support_masks, query)
