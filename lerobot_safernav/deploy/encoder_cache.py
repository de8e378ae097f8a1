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

What the encoder needs from a policy's network is the ``NavigationModel`` interface of
``modeling_navigation`` (per-frame observation and mask tokens, goal tokens, decode, heads), which
every policy type of the package implements (``safernav``, ``vint``, ``gnm``, ``nomad``).

Encoder backends (``IncrementalEncoder(model, backend=...)``): ``"eager"`` runs the model as
configured; ``"channels_last"`` feeds its EfficientNet encoders channels-last inputs (the policies'
default, their config field ``channels_last``), faster on CPUs (``bench/bench_deploy.py``)
with the same outputs to 1e-5; ``"onnxruntime"`` runs the encoder calls and the transformers in ONNX
Runtime (``onnx_encoders``: faster again on CPUs, the same outputs to 1e-5; its export is cached on
disk), with the heads in torch. There is no TorchScript backend: ``torch.jit`` is deprecated in
torch 2.11, and freezing a trace folds BatchNorm into the convolutions, which changes the outputs
beyond the 1e-5 every backend is held to.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_safernav.deploy.options import ENCODER_BACKENDS  # noqa: F401  (its home before options)
from lerobot_safernav.policies.modeling_navigation import NavigationOutput


@dataclass
class EncodedFrame:
    """One context frame's cached work."""

    frame_id: int
    rgb: Tensor  # (3, H, W) normalized; the goal fusion needs it while the frame is the current one
    obs_token: Tensor  # (d,) observation token psi(o)
    mask: Tensor | None  # (1, H, W) binary mask used for this frame (None for vint)
    seg_tokens: Tensor | None  # (G, d) segmentation grid tokens of that mask
    mask_age: int = 0  # context frames between this frame and the frame whose mask it uses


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
            raise IndexError(
                f"candidate nodes {nodes.start}..{nodes.stop - 1} are outside the topomap's 0..{len(self) - 1}"
            )
        return self.images[nodes.start : nodes.stop]


ENCODER_DTYPES = {"float32": None, "bfloat16": torch.bfloat16}


class IncrementalEncoder:
    """Runs a ``NavigationModel`` (``modeling_navigation``; in eval mode) with per-frame caching.

    Backends: ``"eager"`` runs the model as configured; ``"channels_last"`` also makes its EfficientNet
    encoders take channels-last inputs (``EfficientNetB0.use_channels_last``: the policies' default,
    faster on CPUs in ``bench/bench_deploy.py``; same outputs to float rounding).

    ``encoder_dtype`` ``"bfloat16"`` runs the per-frame and per-goal encoders (the EfficientNets, almost
    all of a step's work) under bf16 autocast and the decoder and heads in float32; CPUs with AMX-BF16
    run it faster (``bench/bench_deploy.py`` gives the speed and the outputs' difference to float32,
    which stays the reference in the equality tests)."""

    def __init__(
        self,
        model: nn.Module,
        backend: str = "eager",
        encoder_dtype: str = "float32",
        image_size: tuple[int, int] | None = None,
        context_len: int | None = None,
    ):
        if backend not in ENCODER_BACKENDS:
            raise ValueError(f"unknown encoder backend '{backend}'; expected one of {ENCODER_BACKENDS}")
        if encoder_dtype not in ENCODER_DTYPES:
            raise ValueError(
                f"unknown encoder dtype '{encoder_dtype}'; expected one of {tuple(ENCODER_DTYPES)}"
            )
        self.model = model
        self.backend = backend
        self.encoder_dtype = encoder_dtype
        self.with_masks = bool(model.uses_masks)
        self.cache = FrameTokenCache()
        if backend == "channels_last":
            for module in model.modules():
                if hasattr(module, "use_channels_last"):
                    module.use_channels_last(True)
        # what runs the per-frame and per-goal encoders: the network itself, or its ONNX export
        self.encoders = model
        if backend == "onnxruntime":
            from lerobot_safernav.deploy.onnx_encoders import OnnxEncoders

            if image_size is None or context_len is None:
                raise ValueError(
                    "encoder backend 'onnxruntime' needs the policy's image_size (H, W) and context_len"
                )
            if encoder_dtype != "float32":
                raise ValueError("encoder backend 'onnxruntime' runs float32; use encoder_dtype='float32'")
            self.encoders = OnnxEncoders(model, *image_size, context_len)

    @torch.no_grad()
    def encode_batch(self, rgb: Tensor, masks: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """(N, 3, H, W) frames -> (N, d) observation tokens, and (M, 1, H, W) masks -> (M, G, d)
        segmentation grid tokens (None without masks); one network batch each."""
        with self._encoder_precision():
            obs_tokens = self._model_dtype(self.encoders.encode_observations(rgb))
            seg_tokens = (
                self._model_dtype(self.encoders.encode_masks(masks))
                if self.with_masks and masks is not None
                else None
            )
        return obs_tokens, seg_tokens

    def _model_dtype(self, tokens: Tensor) -> Tensor:
        # autocast hands back bf16 tokens; the decoder and heads run in the model's own dtype
        # (float32, or float64 in the equality tests)
        return tokens.to(next(self.model.parameters()).dtype)

    def _encoder_precision(self):
        dtype = ENCODER_DTYPES[self.encoder_dtype]
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(next(self.model.parameters()).device.type, dtype=dtype)

    def remember_frame(
        self,
        frame_id: int,
        rgb: Tensor,
        obs_token: Tensor,
        mask: Tensor | None = None,
        seg_tokens: Tensor | None = None,
        mask_age: int = 0,
    ) -> EncodedFrame:
        """Cache one encoded frame ((1, 3, H, W) RGB, (1, 1, H, W) mask) under ``frame_id``."""
        if self.with_masks and (mask is None or seg_tokens is None):
            raise ValueError("a SAFER-Nav model needs the frame's traversability mask and its tokens")
        frame = EncodedFrame(
            frame_id,
            rgb[0],
            obs_token,
            mask[0] if self.with_masks else None,
            seg_tokens if self.with_masks else None,
            mask_age,
        )
        self.cache.put(frame)
        return frame

    @torch.no_grad()
    def encode_frame(
        self,
        frame_id: int,
        rgb: Tensor,
        mask: Tensor | None = None,
        *,
        seg_tokens: Tensor | None = None,
        mask_age: int = 0,
    ) -> EncodedFrame:
        """Encode one (1, 3, H, W) frame and, for SAFER-Nav, its (1, 1, H, W) mask, and cache both.

        ``seg_tokens`` given (a held mask's tokens) skips the mask encoding: the tokens of a mask
        depend only on the mask.
        """
        if rgb.dim() != 4 or rgb.shape[0] != 1:
            raise ValueError(f"encode_frame takes one frame (1, 3, H, W), got {tuple(rgb.shape)}")
        if self.with_masks and mask is None:
            raise ValueError("a SAFER-Nav model needs the frame's traversability mask")
        obs_tokens, new_seg = self.encode_batch(rgb, mask if seg_tokens is None else None)
        return self.remember_frame(
            frame_id, rgb, obs_tokens[0], mask, seg_tokens if new_seg is None else new_seg[0], mask_age
        )

    @torch.no_grad()
    def candidates(self, window: Sequence[EncodedFrame], goal_images: Tensor) -> NavigationOutput:
        """Outputs for the context ``window`` (oldest first, current last) against K goal images."""
        self.cache.retain(f.frame_id for f in window)
        return self.candidates_batch([window], [goal_images])[0]

    @torch.no_grad()
    def candidates_batch(
        self,
        windows: Sequence[Sequence[EncodedFrame]],
        goal_images: Sequence[Tensor],
        followed: Sequence[Callable[[Tensor], int]] | None = None,
    ) -> list[NavigationOutput]:
        """:meth:`candidates` of several contexts (one per robot or trial), each against its own K_i
        goal images, as one network batch of sum(K_i) candidates: one output row per candidate.

        ``followed`` (one per context: its (K_i,) distances -> the candidate it follows) matters for
        a network whose action head samples (``samples_actions``, NoMaD: 8 trajectories x 10 U-Net
        passes per row): its heads then sample for the followed candidate only, as NoMaD's
        navigate.py does, and each context's K_i rows repeat that candidate's actions. Otherwise
        every row gets its own actions (the heads are one linear layer or an MLP)."""
        counts = [g.shape[0] for g in goal_images]
        owner = torch.repeat_interleave(torch.arange(len(windows)), torch.tensor(counts)).to(
            goal_images[0].device
        )
        current = torch.stack([w[-1].rgb for w in windows])  # (N, 3, H, W)
        with self._encoder_precision():  # (sum K, d)
            goal_tokens = self._model_dtype(
                self.encoders.encode_goals(current[owner], torch.cat(list(goal_images)))
            )
        obs_tokens = torch.stack([torch.stack([f.obs_token for f in w]) for w in windows])  # (N, T, d)
        z = self.encoders.decode(obs_tokens[owner], goal_tokens)
        seg_tokens = None
        if self.with_masks:
            frame_tokens = torch.stack(
                [torch.stack([f.seg_tokens for f in w]) for w in windows]
            )  # (N, T, G, d)
            seg_tokens = self.encoders.refine_masks(frame_tokens)
            # the same number of candidates per context: its tokens serve them as they are (heads);
            # otherwise one copy per candidate
            seg_tokens = seg_tokens if len(set(counts)) == 1 else seg_tokens[owner]
        per_context = torch.split(torch.arange(owner.numel()), counts)
        if followed is not None and getattr(self.model, "samples_actions", False):
            distance = self.model.distance(z)
            chosen = torch.stack([rows[pick(distance[rows, 0])] for rows, pick in zip(per_context, followed)])
            sampled = self.model.heads(z[chosen])
            out = NavigationOutput(distance, sampled.action[owner], z=z, samples=sampled.samples[owner])
        else:
            out = self.model.heads(z, seg_tokens)
        return [out.rows(rows) for rows in per_context]

    def reset(self) -> None:
        self.cache.clear()


@torch.no_grad()
def full_recompute(
    model: nn.Module,
    context: Tensor,
    goal_images: Tensor,
    masks: Tensor | None = None,
    *,
    batched: bool = True,
) -> NavigationOutput:
    """The naive path: the full network on (context, goal, masks) for every candidate goal.

    ``context`` (T, 3, H, W) and ``masks`` (T, 1, H, W) are the window oldest first; ``goal_images``
    (K, 3, H, W). ``batched``: one forward over the K candidates, as ViNT's navigate.py does; else
    one forward per candidate.
    """
    if model.uses_masks and masks is None:
        raise ValueError("a SAFER-Nav model needs the context's masks")

    def forward(goals: Tensor) -> NavigationOutput:
        k = goals.shape[0]
        ctx = context[None].expand(k, *context.shape)
        return model(ctx, goals, masks[None].expand(k, *masks.shape) if model.uses_masks else None)

    if batched:
        return forward(goal_images)
    return NavigationOutput.cat([forward(goal_images[i : i + 1]) for i in range(goal_images.shape[0])])
