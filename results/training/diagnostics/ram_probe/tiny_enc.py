import torch
from torch import nn
class TinyEncoder(nn.Module):
    """4 strided convs, spatial map flattened (POOL=0) or averaged (POOL=1) -> num_features."""
    def __init__(self, in_channels=3, dropout_rate=0.0, pool=False, width=1):
        super().__init__()
        w = [32 * width, 64 * width, 96 * width, 128 * width]
        self.features = nn.Sequential(nn.Conv2d(in_channels, w[0], 5, 2, 2), nn.ReLU(), nn.Conv2d(w[0], w[1], 3, 2, 1), nn.ReLU(),
            nn.Conv2d(w[1], w[2], 3, 2, 1), nn.ReLU(), nn.Conv2d(w[2], w[3], 3, 2, 1), nn.ReLU())
        self.pool = pool; self.num_features = 256
        self.proj = nn.Sequential(nn.Flatten(), nn.LazyLinear(256), nn.ReLU()) if not pool else nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(w[3], 256), nn.ReLU())
    def set_batch_norm_momentum(self, m): return self
    def use_channels_last(self, e=True): return self
    def extract_features(self, x): return self.features(x)
    def pooled_features(self, x): return self.proj(self.features(x))
