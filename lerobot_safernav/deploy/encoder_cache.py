"""Incremental encoding: each frame is encoded once and reused while it stays in the context.

A naive control step (ViNT's navigate.py) stacks the 6 context frames with every candidate
topomap node and runs the whole network on the batch: 6 observation encodings, 6 mask encodings
and one goal-fusion encoding per candidate, although only one frame is new. Here:

* the observation token psi(o) and the 4 segmentation grid tokens of a frame are computed when the
  frame enters the context (:meth:`IncrementalEncoder.encode_frame`) and kept in a
  :class:`FrameTokenCache` keyed by frame id until the frame leaves the window;
* the goal-fusion tokens phi(o_t, o_s) depend on the current frame, so they are recomputed every
  step, but for all candidate nodes in one batch, against goal images preprocessed once
  (:class:`GoalImageCache`);
* the 6 observation tokens and the 24 refined segmentation tokens are the same for every
  candidate: they are computed once and expanded (no copy) over the candidate batch for the
  decoder and the heads.

:func:`full_recompute` is the naive path (``model(...)`` over the candidates, with or without
batching). The tests check that both paths agree to 1e-10 in float64 (the same computation) and to
1e-5 in the policy's outputs (metres, distances) in float32.

Encoder backends (``IncrementalEncoder(model, backend=...)``): ``"eager"`` calls the model's own
methods; ``"channels_last"`` runs copies of the three EfficientNet encoders in channels-last memory
layout, which measured faster on a 2-core CPU (``bench/bench_deploy.py``) and gives the same
outputs to 1e-5; the copies are made when the encoder is built, so build the Navigator after
loading the weights. TorchScript (trace + freeze, BatchNorm folded into the convolutions) was tried
and dropped: it was no faster than channels-last, its outputs differed from the model's by more
than 1e-5 after the heads, and ``torch.jit`` is deprecated in torch 2.11. ONNX Runtime is not
installed here.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn


@dataclass
class CandidateOutputs:
    """The network's outputs for K candidate goals, in network units (positions / spacing)."""

    distance: Tensor  # (K,) temporal distance, in frames
    action: Tensor  # (K, H, 4) main action
    seg_action: Tensor | None  # (K, H, 4) segmentation-only action (safernav with that branch)


@dataclass
class EncodedFrame:
    """One context frame's cached work."""

    frame_id: int
    rgb: Tensor  # (3, H, W) normalized; the goal fusion needs it while the frame is the current one
    obs_token: Tensor  # (d,) observation token psi(o)
    mask: Tensor | None  # (1, H, W) binary mask used for this frame (None for vint)
    seg_tokens: Tensor | None  # (G, d) segmentation grid tokens of that mask
    mask_age: int = 0  # context frames between this frame and the frame whose mask it uses


def uses_masks(model: nn.Module) -> bool:
    """SAFER-Nav networks have a segmentation branch; ViNT's have not."""
    return hasattr(model, "seg_branch")


class FrameTokenCache:
    """Per-frame tokens keyed by frame id, pruned to the frames still in the context window."""

    def __init__(self) -> None:
        self._frames: dict[int, EncodedFrame] = {}

    def __contains__(self, frame_id: int) -> bool:
        return frame_id in self._frames

    def __len__(self) -> int:
        return len(self._frames)

    def get(self, frame_id: int) -> EncodedFrame:
        if frame_id not in self._frames:
            raise KeyError(f"frame {frame_id} is not cached (cached: {sorted(self._frames)})")
        return self._frames[frame_id]

    def put(self, frame: EncodedFrame) -> None:
        self._frames[frame.frame_id] = frame

    def retain(self, frame_ids: Iterable[int]) -> None:
        keep = set(frame_ids)
        for frame_id in [f for f in self._frames if f not in keep]:
            del self._frames[frame_id]

    def clear(self) -> None:
        self._frames.clear()


class GoalImageCache:
    """Topomap node images preprocessed once: (N, 3, H, W) normalized, indexed by node range."""

    def __init__(self, goal_images: Tensor):
        if goal_images.dim() != 4 or goal_images.shape[1] != 3:
            raise ValueError(f"goal images must be (N, 3, H, W), got {tuple(goal_images.shape)}")
        self.images = goal_images

    def __len__(self) -> int:
        return self.images.shape[0]

    def window(self, nodes: range) -> Tensor:
        if nodes.start < 0 or nodes.stop > len(self) or len(nodes) == 0:
            raise IndexError(f"candidate nodes {nodes.start}..{nodes.stop - 1} are outside the topomap's 0..{len(self) - 1}")
        return self.images[nodes.start : nodes.stop]


ENCODER_BACKENDS = ("eager", "channels_last")


class ObservationTokenEncoder(nn.Module):
    """psi then the 1280 -> d projection: ``ViNTBackbone.encode_frames`` as a standalone module."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.encoder, self.compress = backbone.obs_encoder, backbone.compress_obs_enc

    def forward(self, frames: Tensor) -> Tensor:
        return self.compress(self.encoder.pooled_features(frames))


class GoalTokenEncoder(nn.Module):
    """phi on (current, goal) stacked on channels: ``ViNTBackbone.encode_goals`` as a module."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.encoder, self.compress = backbone.goal_encoder, backbone.compress_goal_enc

    def forward(self, current: Tensor, goal: Tensor) -> Tensor:
        return self.compress(self.encoder.pooled_features(torch.cat([current, goal], dim=1)))


class SegFrameTokenEncoder(nn.Module):
    """Mask -> one-hot -> adapter -> EfficientNet grid -> projection: ``SegmentationBranch.encode_frames``."""

    def __init__(self, seg_branch: nn.Module):
        super().__init__()
        self.adapter, self.encoder, self.projection = seg_branch.adapter, seg_branch.encoder, seg_branch.projection

    def forward(self, traversable: Tensor) -> Tensor:
        one_hot = torch.cat([traversable, 1.0 - traversable], dim=1)
        features = self.encoder.extract_features(self.adapter(one_hot))
        return self.projection(features.flatten(2).transpose(1, 2))


def _channels_last(module: nn.Module) -> Callable[..., Tensor]:
    fast = copy.deepcopy(module).to(memory_format=torch.channels_last)

    def run(*images: Tensor) -> Tensor:
        return fast(*(x.contiguous(memory_format=torch.channels_last) for x in images))

    return run


class IncrementalEncoder:
    """Runs a ``SaferNavModel`` or ``ViNTModel`` (in eval mode) with per-frame caching."""

    def __init__(self, model: nn.Module, backend: str = "eager"):
        if backend not in ENCODER_BACKENDS:
            raise ValueError(f"unknown encoder backend '{backend}'; expected one of {ENCODER_BACKENDS}")
        self.model = model
        self.backend = backend
        self.with_masks = uses_masks(model)
        self.cache = FrameTokenCache()
        self._build_encoders(backend)

    def _build_encoders(self, backend: str) -> None:
        backbone = self.model.backbone
        if backend == "eager" or backbone.obs_encoder.channels_last:  # the policy's encoders already run channels-last
            self.encode_obs, self.encode_goals = backbone.encode_frames, backbone.encode_goals
            self.encode_seg = self.model.seg_branch.encode_frames if self.with_masks else None
            return
        # channels_last: copies, so the policy's own weights keep their layout (training, export).
        self.encode_obs = _channels_last(ObservationTokenEncoder(backbone))
        self.encode_goals = _channels_last(GoalTokenEncoder(backbone))
        self.encode_seg = _channels_last(SegFrameTokenEncoder(self.model.seg_branch)) if self.with_masks else None

    @torch.no_grad()
    def encode_frame(self, frame_id: int, rgb: Tensor, mask: Tensor | None = None, *, seg_tokens: Tensor | None = None, mask_age: int = 0) -> EncodedFrame:
        """Encode one (1, 3, H, W) frame and, for SAFER-Nav, its (1, 1, H, W) mask, and cache both.

        ``seg_tokens`` given (a held mask's tokens) skips the mask encoding: the tokens of a mask
        depend only on the mask.
        """
        if rgb.dim() != 4 or rgb.shape[0] != 1:
            raise ValueError(f"encode_frame takes one frame (1, 3, H, W), got {tuple(rgb.shape)}")
        obs_token = self.encode_obs(rgb)[0]
        if self.with_masks:
            if mask is None:
                raise ValueError("a SAFER-Nav model needs the frame's traversability mask")
            if seg_tokens is None:
                seg_tokens = self.encode_seg(mask)[0]
            mask = mask[0]
        else:
            mask, seg_tokens = None, None
        frame = EncodedFrame(frame_id, rgb[0], obs_token, mask, seg_tokens, mask_age)
        self.cache.put(frame)
        return frame

    @torch.no_grad()
    def candidates(self, window: Sequence[EncodedFrame], goal_images: Tensor) -> CandidateOutputs:
        """Outputs for the context ``window`` (oldest first, current last) against K goal images."""
        self.cache.retain(f.frame_id for f in window)
        num_goals = goal_images.shape[0]
        backbone = self.model.backbone
        current = window[-1].rgb[None].expand(num_goals, -1, -1, -1)
        goal_tokens = self.encode_goals(current, goal_images)  # (K, d): one batch for all candidates
        obs_tokens = torch.stack([f.obs_token for f in window])[None].expand(num_goals, -1, -1)
        z = backbone.decode(obs_tokens, goal_tokens)
        if not self.with_masks:
            distance, action = self.model.heads(z)
            return CandidateOutputs(distance[:, 0], action, None)
        frame_tokens = torch.stack([f.seg_tokens for f in window])[None]  # (1, T, G, d)
        seg_tokens = self.model.seg_branch.refine(frame_tokens).expand(num_goals, -1, -1)
        out = self.model.heads(z, seg_tokens)
        return CandidateOutputs(out.distance[:, 0], out.action, out.seg_action)

    def reset(self) -> None:
        self.cache.clear()


@torch.no_grad()
def full_recompute(model: nn.Module, context: Tensor, goal_images: Tensor, masks: Tensor | None = None, *, batched: bool = True) -> CandidateOutputs:
    """The naive path: the full network on (context, goal, masks) for every candidate goal.

    ``context`` (T, 3, H, W) and ``masks`` (T, 1, H, W) are the window oldest first; ``goal_images``
    (K, 3, H, W). ``batched``: one forward over the K candidates, as ViNT's navigate.py does; else
    one forward per candidate.
    """
    with_masks = uses_masks(model)
    if with_masks and masks is None:
        raise ValueError("a SAFER-Nav model needs the context's masks")

    def forward(goals: Tensor) -> CandidateOutputs:
        k = goals.shape[0]
        ctx = context[None].expand(k, *context.shape)
        if not with_masks:
            distance, action = model(ctx, goals)
            return CandidateOutputs(distance[:, 0], action, None)
        out = model(ctx, goals, masks[None].expand(k, *masks.shape))
        return CandidateOutputs(out.distance[:, 0], out.action, out.seg_action)

    if batched:
        return forward(goal_images)
    parts = [forward(goal_images[i : i + 1]) for i in range(goal_images.shape[0])]
    return CandidateOutputs(
        torch.cat([p.distance for p in parts]),
        torch.cat([p.action for p in parts]),
        None if parts[0].seg_action is None else torch.cat([p.seg_action for p in parts]),
    )
