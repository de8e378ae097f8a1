"""Observation tokens of a frozen ViNT backbone, computed once per dataset frame during training.

With ``freeze_backbone`` (paper §4.5) the observation encoder psi is a fixed, deterministic function
(eval mode, no gradient), and each dataset frame enters the contexts of up to six samples per epoch
and every epoch again. :class:`DatasetFrameTokens` keeps psi(o) per absolute dataset frame index
(LeRobot's ``index``), so a training step encodes only the frames it has not seen: about one per
sample in the first epoch, none afterwards, instead of six. The goal-fusion token phi(o_t, o_s) is
still computed every step: a sample draws one of ~21 goals per epoch, so pairs rarely repeat.

It can never serve a stale token silently:

* every stored token carries two checksums of its frame's pixels (fixed random projections of the
  normalized frame, in float64); a lookup hits only if the frame given now has the same checksums,
  so another dataset, an image augmentation or a changed preprocessing re-encodes the frame;
* the cache remembers the backbone's parameters and buffers (storage and in-place version counter of
  each): loading other weights, an optimizer step on them or moving the model clears it.

The deployment runtime keeps its own per-frame cache (``deploy.encoder_cache``), keyed by the frames
of the live context instead of dataset indices.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

CHECKSUM_SEED = 20261215
CHECKSUM_RTOL = (
    1e-9  # float64 checksums of one frame differ by ~1e-15 between batchings; other frames by far more
)


def window_frame_indices(index: Tensor, frames_is_pad: Tensor, context_size: int) -> Tensor:
    """Absolute dataset indices of a window's first F frames (deltas -P .. F-1-P), oldest first: (B, F).

    ``index``: (B,) LeRobot's ``index`` of each window's frame at delta 0; ``frames_is_pad``: (B, F)
    the window's padding flags for those deltas. LeRobot fills a slot before the episode start with
    its first frame and a slot past its end with its last frame (it clamps the query indices), which
    are the first and last unpadded slots' frames."""
    frames = frames_is_pad.shape[1]
    positions = torch.arange(frames, device=index.device)
    deltas = positions - context_size
    real = (~frames_is_pad).to(torch.int64)
    first_real = real.argmax(dim=1)  # slot of the episode's first frame in the window
    last_real = frames - 1 - real.flip(1).argmax(dim=1)
    slots = torch.minimum(torch.maximum(positions[None], first_real[:, None]), last_real[:, None])
    return index.reshape(-1, 1).to(torch.int64) + deltas[slots]


def parameter_fingerprint(module: nn.Module) -> tuple:
    """Changes whenever a parameter or buffer is replaced, moved or modified in place."""
    return tuple((t.data_ptr(), t._version) for t in (*module.parameters(), *module.buffers()))


class DatasetFrameTokens:
    """psi(o) per absolute dataset frame index, verified by pixel checksums (see the module docstring)."""

    def __init__(self, token_dim: int) -> None:
        self.token_dim = token_dim
        self.hits = 0
        self.misses = 0
        self._fingerprint: tuple | None = None
        self._projection: Tensor | None = None
        self._reset_storage()

    def _reset_storage(self) -> None:
        self._tokens: Tensor | None = None  # (capacity, d)
        self._checks: Tensor | None = None  # (capacity, 2) float64
        self._filled: Tensor | None = None  # (capacity,) bool

    def __len__(self) -> int:
        return 0 if self._filled is None else int(self._filled.sum())

    def clear(self) -> None:
        self._reset_storage()

    def checksums(self, frames: Tensor) -> Tensor:
        """(N, C, H, W) frames -> (N, 2) float64 projections onto fixed random directions."""
        flat = frames.detach().reshape(frames.shape[0], -1).to(torch.float64)
        if (
            self._projection is None
            or self._projection.shape[1] != flat.shape[1]
            or self._projection.device != flat.device
        ):
            generator = torch.Generator().manual_seed(CHECKSUM_SEED)
            self._projection = torch.randn(2, flat.shape[1], generator=generator, dtype=torch.float64).to(
                flat.device
            )
        return flat @ self._projection.T

    def _ensure_capacity(self, max_index: int, like: Tensor) -> None:
        needed = max_index + 1
        if (
            self._tokens is not None
            and self._tokens.shape[0] >= needed
            and self._tokens.device == like.device
        ):
            return
        capacity = max(needed, 2 * (0 if self._tokens is None else self._tokens.shape[0]), 1024)
        tokens = torch.zeros(capacity, self.token_dim, dtype=like.dtype, device=like.device)
        checks = torch.zeros(capacity, 2, dtype=torch.float64, device=like.device)
        filled = torch.zeros(capacity, dtype=torch.bool, device=like.device)
        if self._tokens is not None:
            old = self._tokens.shape[0]
            tokens[:old], checks[:old], filled[:old] = (
                self._tokens.to(like.device),
                self._checks.to(like.device),
                self._filled.to(like.device),
            )
        self._tokens, self._checks, self._filled = tokens, checks, filled

    @torch.no_grad()
    def tokens_for(
        self, frames: Tensor, indices: Tensor, encode: Callable[[Tensor], Tensor], backbone: nn.Module
    ) -> Tensor:
        """Observation tokens of ``frames`` (N, C, H, W) at dataset ``indices`` (N,): cached ones
        where the checksum matches, ``encode(frames[missing])`` for the rest (stored). -> (N, d)."""
        fingerprint = parameter_fingerprint(backbone)
        if fingerprint != self._fingerprint:
            self.clear()
            self._fingerprint = fingerprint
        indices = indices.reshape(-1).to(torch.int64)
        checks = self.checksums(frames)
        self._ensure_capacity(int(indices.max()), frames)
        device_indices = indices.to(self._tokens.device)
        stored = self._checks[device_indices]
        hit = self._filled[device_indices] & torch.isclose(stored, checks, rtol=CHECKSUM_RTOL, atol=0.0).all(
            dim=1
        )
        out = self._tokens[device_indices].clone()
        missing = (~hit).nonzero().flatten()
        if missing.numel():
            # a frame may appear in several samples of one batch: encode each once
            unique, inverse = torch.unique(device_indices[missing], return_inverse=True)
            first = _first_positions(inverse, missing, len(unique))
            encoded = encode(frames[first]).to(out.dtype)
            out[missing] = encoded[inverse]
            self._tokens[unique] = encoded
            self._checks[unique] = checks[first]
            self._filled[unique] = True
        self.hits += int(hit.sum())
        self.misses += int(missing.numel())
        return out


def _first_positions(inverse: Tensor, positions: Tensor, count: int) -> Tensor:
    """For each of ``count`` groups (``inverse`` maps each element to its group), the position of one
    of its elements."""
    first = torch.empty(count, dtype=positions.dtype, device=positions.device)
    first[inverse] = positions  # the last writer wins: any member of the group will do
    return first
