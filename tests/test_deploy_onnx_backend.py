"""The ONNX Runtime backend (``deploy.onnx_encoders``) on a toy network, fast enough for the quick tier:
the same outputs as torch at every batch size, and the on-disk cache keyed by the weights. The
policies' own networks go through it in ``test_deploy_incremental`` (slow: their exports take minutes)."""

import pytest
import torch
from torch import nn

from lerobot_safernav.deploy import onnx_encoders
from lerobot_safernav.deploy.onnx_encoders import OnnxEncoders

pytest.importorskip("onnxruntime")

HEIGHT, WIDTH, CONTEXT = 8, 10, 3


class ToyNetwork(nn.Module):
    """The methods the backend exports for a network that reads no masks, on tiny layers."""

    def __init__(self):
        super().__init__()
        self.obs = nn.Sequential(nn.Conv2d(3, 4, 3, stride=2), nn.ReLU(), nn.Flatten(), nn.LazyLinear(6))
        self.goal = nn.Sequential(nn.Conv2d(6, 4, 3, stride=2), nn.ReLU(), nn.Flatten(), nn.LazyLinear(6))
        self.obs(torch.zeros(1, 3, HEIGHT, WIDTH))
        self.goal(torch.zeros(1, 6, HEIGHT, WIDTH))
        self.head = nn.Linear(6 * (CONTEXT + 1), 5)

    def encode_observations(self, frames):
        return self.obs(frames)

    def encode_goals(self, current, goals):
        return self.goal(torch.cat([current, goals], dim=1))

    def decode(self, obs_tokens, goal_tokens):
        return self.head(torch.cat([obs_tokens.flatten(1), goal_tokens], dim=1))


@pytest.fixture
def toy(tmp_path, monkeypatch):
    monkeypatch.setenv(onnx_encoders.CACHE_ENV, str(tmp_path / "onnx"))
    torch.manual_seed(0)
    return ToyNetwork().eval()


def test_onnx_backend_gives_torchs_outputs_at_any_batch_size_and_reuses_its_cache(toy, monkeypatch):
    backend = OnnxEncoders(toy, HEIGHT, WIDTH, CONTEXT, threads=1)
    assert set(backend.sessions) == {"encode_observations", "encode_goals", "decode"}
    g = torch.Generator().manual_seed(1)
    for batch in (1, 5):
        frames = torch.rand(batch, 3, HEIGHT, WIDTH, generator=g)
        goals = torch.rand(batch, 3, HEIGHT, WIDTH, generator=g)
        tokens = torch.rand(batch, CONTEXT, 6, generator=g)
        with torch.no_grad():
            goal_tokens = toy.encode_goals(frames, goals)
            for ours, torchs in [
                (backend.encode_observations(frames), toy.encode_observations(frames)),
                (backend.encode_goals(frames, goals), goal_tokens),
                (backend.decode(tokens, goal_tokens), toy.decode(tokens, goal_tokens)),
            ]:
                torch.testing.assert_close(ours, torchs, atol=1e-5, rtol=0)

    def no_export(*args):
        raise AssertionError(f"{args[1]} was exported again for the same weights")

    monkeypatch.setattr(onnx_encoders, "export", no_export)
    OnnxEncoders(toy, HEIGHT, WIDTH, CONTEXT, threads=1)  # every graph from the cache


def test_the_cache_key_changes_with_any_weight():
    torch.manual_seed(0)
    toy = ToyNetwork()
    key = onnx_encoders.weights_fingerprint(toy)
    assert onnx_encoders.weights_fingerprint(ToyNetwork().requires_grad_(False)) != key  # other weights
    torch.manual_seed(0)
    same = ToyNetwork()
    assert onnx_encoders.weights_fingerprint(same) == key
    with torch.no_grad():
        same.head.bias[0] += 1e-6
    assert onnx_encoders.weights_fingerprint(same) != key
