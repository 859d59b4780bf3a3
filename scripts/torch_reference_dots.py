# An independent PyTorch copy of the `tiny` preset (concat or correlation volume) trained on fresh
# random-dot pairs, as a reference for crates/stereodnn-model/examples/learn_dots.rs: it tells a bug
# in our stack from a property of the architecture. Not part of the product.
#   python scripts/torch_reference_dots.py concat|correlation STEPS LR [he]   (env: BN=1, LINEAR_LAST=1)
# Needs torch (pip install torch), which the project's venv does not install.
import torch, torch.nn as nn, torch.nn.functional as F, sys
torch.manual_seed(1); torch.set_num_threads(1)
kind = sys.argv[1] if len(sys.argv) > 1 else 'concat'
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 300
lr = float(sys.argv[3]) if len(sys.argv) > 3 else 1e-4
D, H, W = 16, 48, 96
P = D // 2
import os
BN = os.environ.get('BN') is not None
LINEAR_LAST = os.environ.get('LINEAR_LAST') is not None
class Net(nn.Module):
    def __init__(s):
        super().__init__()
        s.c1 = nn.Conv2d(3, 32, 5, 2, 2); s.cs = nn.ModuleList([nn.Conv2d(32, 32, 3, 1, 1) for _ in range(4)])
        cin = 64 if kind == 'concat' else 1
        s.d0a = nn.Conv3d(cin, 16, 3, 1, 1); s.d0b = nn.Conv3d(16, 16, 3, 1, 1); s.d0c = nn.Conv3d(16, 32, 3, 2, 1)
        s.d1a = nn.Conv3d(32, 32, 3, 1, 1); s.d1b = nn.Conv3d(32, 32, 3, 1, 1); s.d1c = nn.Conv3d(32, 64, 3, 2, 1)
        s.ma = nn.Conv3d(64, 64, 3, 1, 1); s.mb = nn.Conv3d(64, 64, 3, 1, 1)
        s.u1 = nn.ConvTranspose3d(64, 32, 3, 2, 1, 1); s.u0 = nn.ConvTranspose3d(32, 16, 3, 2, 1, 1)
        s.up = nn.ConvTranspose3d(16, 1, 3, 2, 1, 1)
        s.bn = nn.ModuleDict({k: nn.BatchNorm3d(c) for k, c in [('d0a',16),('d0b',16),('d0c',32),('d1a',32),('d1b',32),('d1c',64),('ma',64),('mb',64),('u1',32),('u0',16)]}) if BN else None
    def n(s, k, x):
        return s.bn[k](x) if s.bn is not None else x
    def feat(s, x):
        x = F.elu(s.c1(x))
        for i, c in enumerate(s.cs):
            x = c(x)
            if not (LINEAR_LAST and i == len(s.cs) - 1): x = F.elu(x)
        return x
    def forward(s, l, r):
        fl, fr = s.feat(l), s.feat(r)
        vols = []
        for j in range(P):
            sh = F.pad(fr[..., :fr.shape[-1] - j], (j, 0)) if j > 0 else fr
            vols.append(torch.cat([fl, sh], 1) if kind == 'concat' else (fl * sh).sum(1, keepdim=True))
        v = torch.stack(vols, 2)
        x = F.elu(s.n('d0a', s.d0a(v))); s0 = F.elu(s.n('d0b', s.d0b(x))); x = F.elu(s.n('d0c', s.d0c(s0)))
        x = F.elu(s.n('d1a', s.d1a(x))); s1 = F.elu(s.n('d1b', s.d1b(x))); x = F.elu(s.n('d1c', s.d1c(s1)))
        x = F.elu(s.n('ma', s.ma(x))); x = F.elu(s.n('mb', s.mb(x)))
        x = F.elu(F.elu(s.n('u1', s.u1(x))) + s1); x = F.elu(F.elu(s.n('u0', s.u0(x))) + s0)
        cost = s.up(x)[:, 0, :D]
        p = F.softmax(-cost, 1)
        return (p * torch.arange(D, dtype=torch.float32).view(1, D, 1, 1)).sum(1, keepdim=True)
def pair(g):
    pad = D; rw = W + pad
    dots = torch.rand(3, H, rw, generator=g)
    dbg = int(torch.rand(1, generator=g) * 0.5 * D); dfg = int(torch.rand(1, generator=g) * (D - 1))
    x0 = int(torch.rand(1, generator=g) * W * 0.6); y0 = int(torch.rand(1, generator=g) * H * 0.6)
    ww = W // 4 + int(torch.rand(1, generator=g) * W * 0.3); hh = H // 4 + int(torch.rand(1, generator=g) * H * 0.3)
    d = torch.full((H, W), dbg, dtype=torch.long); d[y0:y0 + hh, x0:x0 + ww] = dfg
    xs = torch.arange(W).view(1, W) + pad - d
    left = torch.gather(dots, 2, xs.unsqueeze(0).expand(3, H, W))
    right = dots[:, :, pad:]
    return left[None], right[None], d[None, None].float()
net = Net()
if len(sys.argv) > 4 and sys.argv[4] == 'he':
    for m in net.modules():
        if isinstance(m, (nn.Conv2d, nn.Conv3d)):
            nn.init.kaiming_normal_(m.weight, nonlinearity='relu'); nn.init.zeros_(m.bias)
        elif isinstance(m, nn.ConvTranspose3d):
            fan = m.weight.shape[0] * 27 / 8
            nn.init.normal_(m.weight, 0, (2 / fan) ** 0.5); nn.init.zeros_(m.bias)
    with torch.no_grad(): net.up.weight.mul_(0.1)  # the logits layer starts small, as in layers.rs
opt = torch.optim.Adam(net.parameters(), lr=lr); g = torch.Generator().manual_seed(7); acc = 0
for step in range(1, steps + 1):
    l, r, t = pair(g)
    loss = (net(l, r) - t).abs().mean(); opt.zero_grad(); loss.backward(); opt.step(); acc += loss.item()
    if step % 25 == 0: print(f'step {step}: L1 {acc / 25:.3f}', flush=True); acc = 0
