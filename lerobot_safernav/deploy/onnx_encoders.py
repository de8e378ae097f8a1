"""ONNX Runtime for the network calls of a control step (``NavigatorConfig.encoder_backend="onnxruntime"``).

The EfficientNet-B0 calls of a step (the new frame's observation and mask encoders, the goal fusion
over the candidate nodes) and the two transformers are almost all of its time, and ONNX Runtime runs
them faster than torch on CPUs, with tokens equal to float rounding (``bench/bench_encoder_backends.py``
compares the two and bf16 autocast; results/deploy/README.md). So this backend exports those methods of
the policy's network with ``torch.onnx.export`` (dynamo, a dynamic batch dimension) and runs them in
``onnxruntime`` sessions; the heads stay in torch. ORT's threads do not spin between calls: with torch
running in between, spinning threads compete with torch's for the cores.

Exporting takes seconds per call, so the ONNX files are cached on disk under a fingerprint of the
network's weights (``$SAFERNAV_ONNX_CACHE``, default ``~/.cache/lerobot_safernav/onnx``): a changed
checkpoint never reuses a stale graph, and a restart of the robot loads in a fraction of a second.
torch stays the reference: the tests check this backend against it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

CACHE_ENV = "SAFERNAV_ONNX_CACHE"
MAX_BATCH = 4096


def onnx_cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "lerobot_safernav" / "onnx")


def weights_fingerprint(model: nn.Module) -> str:
    """sha256 of every parameter and buffer (names, shapes, dtypes, values): the cache key."""
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(f"{name}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:24]


class _OneInput(nn.Module):
    """An encoder method of one tensor as a module (what the exporter takes)."""

    def __init__(self, model: nn.Module, method: str):
        super().__init__()
        self.model, self.method = model, method

    def forward(self, x: Tensor) -> Tensor:
        return getattr(self.model, self.method)(x)


class _TwoInputs(_OneInput):
    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        return getattr(self.model, self.method)(x, y)


class OnnxEncoders:
    """``encode_observations`` / ``encode_masks`` / ``encode_goals`` / ``decode`` / ``refine_masks`` of
    ``model`` in ONNX Runtime: the same signatures and outputs as the model's methods (float32 tensors
    on the CPU)."""

    def __init__(
        self, model: nn.Module, height: int, width: int, context_len: int, threads: int | None = None
    ):
        try:
            import onnxruntime as ort
        except ImportError as err:  # pragma: no cover - a dependency of the package
            raise ImportError(
                "encoder_backend='onnxruntime' needs onnxruntime, onnx and onnxscript (pip install them)"
            ) from err
        if next(model.parameters()).device.type != "cpu":
            raise ValueError("encoder_backend='onnxruntime' runs on the CPU; use channels_last on a GPU")
        self.model = model
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # torch runs between the sessions' calls (heads, blending): ORT's worker threads must not
        # busy-wait for the next call on the cores torch needs meanwhile
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        folder = onnx_cache_dir() / (
            f"{type(model).__name__}-{height}x{width}-T{context_len}-{weights_fingerprint(model)}"
        )
        self.sessions = {}
        for method, args in example_inputs(model, height, width, context_len).items():
            path = folder / f"{method}.onnx"
            if not path.is_file():
                export(model, method, args, path)
            self.sessions[method] = ort.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )

    def _run(self, method: str, *inputs: Tensor) -> Tensor:
        session = self.sessions[method]
        feeds = {
            arg.name: np.ascontiguousarray(x.detach().float().cpu().numpy())
            for arg, x in zip(session.get_inputs(), inputs)
        }
        return torch.from_numpy(session.run(None, feeds)[0])

    def encode_observations(self, frames: Tensor) -> Tensor:
        return self._run("encode_observations", frames)

    def encode_masks(self, masks: Tensor) -> Tensor:
        return self._run("encode_masks", masks)

    def encode_goals(self, current: Tensor, goals: Tensor) -> Tensor:
        return self._run("encode_goals", current, goals)

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        return self._run("decode", obs_tokens, goal_tokens)

    def refine_masks(self, frame_tokens: Tensor) -> Tensor:
        return self._run("refine_masks", frame_tokens)


def example_inputs(model: nn.Module, height: int, width: int, context_len: int) -> dict:
    """{method: example arguments (batch 2)} of what runs in ONNX Runtime: the three encoders, the
    context decoder (the 4-layer transformer, NoMaD's included) and, for SAFER-Nav, the segmentation
    tokens' transformer. The heads (and NoMaD's denoising) stay in torch."""
    # distinct tensors: an export given one tensor for two arguments may treat them as one input
    frames, goals = torch.rand(2, 3, height, width), torch.rand(2, 3, height, width)
    with torch.no_grad():
        obs = model.encode_observations(frames)
        goal = model.encode_goals(frames, goals)
    examples = {
        "encode_observations": (frames,),
        "encode_goals": (frames, goals),
    }
    examples["decode"] = (obs[:, None].expand(-1, context_len, -1).contiguous(), goal)
    if getattr(model, "uses_masks", False):
        masks = torch.rand(2, 1, height, width).round()
        with torch.no_grad():
            seg = model.encode_masks(masks)
        examples["encode_masks"] = (masks,)
        examples["refine_masks"] = (seg[:, None].expand(-1, context_len, -1, -1).contiguous(),)
    return examples


def export(model: nn.Module, method: str, args: tuple[Tensor, ...], path: Path) -> Path:
    """Export ``model.<method>`` with a dynamic batch dimension to ``path`` (written atomically)."""
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    names = ["x", "y"][: len(args)]
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # the exporter narrates each pass and warns about deprecated APIs
        program = torch.onnx.export(
            (_OneInput if len(args) == 1 else _TwoInputs)(model, method).eval(),
            args,
            dynamo=True,
            input_names=names,
            dynamic_shapes={name: {0: batch} for name in names},
        )
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_bytes(program.model_proto.SerializeToString())
    tmp.replace(path)
    return path
