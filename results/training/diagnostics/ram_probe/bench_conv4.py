import time, torch, os
torch.set_num_threads(1)
from lerobot_safernav.networks.image_encoders import Conv4Encoder
e = Conv4Encoder(3, 0.0)
x = torch.randn(448, 3, 64, 85)
def run(enc, x, n=5, cl=False, bf16=False):
    enc.use_channels_last(cl)
    ts=[]
    for i in range(n+1):
        t=time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            y = enc.pooled_features(x)
        y.float().sum().backward()
        ts.append(time.perf_counter()-t)
    return min(ts[1:])
print(os.getloadavg())
print("fwd only nchw", end=" ")
with torch.no_grad():
    t=time.perf_counter(); e.pooled_features(x); e.pooled_features(x); print((time.perf_counter()-t)/2)
for cl in (False, True):
    for bf in (False, True):
        print("channels_last", cl, "bf16", bf, round(run(e, x, 3, cl, bf), 3))
