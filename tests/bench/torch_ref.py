#!/usr/bin/python3
"""torch_ref.py -- the nbtf decoder rebuilt in PyTorch, as an independent
check of our kernels and a speed reference.

  torch_ref.py --tier paper --weights W.bin --io IO.bin --nbtf-json LINE.json
               [--threads 2] [--batch 65536] [--reps 3]

W.bin and IO.bin come from `nbtf bench decoder --dump-weights W.bin
--dump-io IO.bin` (raw float32: params in the core/decoder.h layout; then
inp (n,14), z (n,3), dinp (n,14) and dparams for L = sum(z)). The script
loads the same weights into nn.Linear layers, checks z, dinp and dparams
against nbtf's (tolerances printed), times forward, fit step (forward +
backward to the inputs) and train step (+ backward to the weights) at the
same batch and thread count, and prints one JSON line with both speeds
and the ratios. Exit status 1 if the outputs disagree.
"""
import argparse, json, sys, time
import numpy as np
import torch

SLOPE = 0.01
DIMS = {"paper": (256, 128), "medium": (128, 64), "small": (64, 32)}


class Decoder(torch.nn.Module):
    """14 -> H, two residual bottlenecks H -> B -> H, H -> 3; lrelu inside."""
    def __init__(self, H, B):
        super().__init__()
        self.l0 = torch.nn.Linear(14, H)
        self.down = torch.nn.ModuleList([torch.nn.Linear(H, B) for _ in range(2)])
        self.up = torch.nn.ModuleList([torch.nn.Linear(B, H) for _ in range(2)])
        self.out = torch.nn.Linear(H, 3)

    def layers(self):  # in the flat order of core/decoder.h
        return [self.l0, self.down[0], self.up[0], self.down[1], self.up[1], self.out]

    def forward(self, x):
        f = torch.nn.functional.leaky_relu
        x = f(self.l0(x), SLOPE)
        for d, u in zip(self.down, self.up):
            x = f(x + u(f(d(x), SLOPE)), SLOPE)
        return self.out(x)

    def load_flat(self, p):
        o = 0
        with torch.no_grad():
            for l in self.layers():
                n = l.weight.numel()
                l.weight.copy_(torch.from_numpy(p[o:o + n].reshape(l.weight.shape))); o += n
                n = l.bias.numel()
                l.bias.copy_(torch.from_numpy(p[o:o + n])); o += n
        return o

    def flat_grad(self):
        return torch.cat([t.grad.reshape(-1) for l in self.layers() for t in (l.weight, l.bias)])


def median_time(fn, reps):
    fn()  # warm-up
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter(); fn(); ts.append(time.perf_counter() - t0)
    return sorted(ts)[len(ts) // 2]


def report(name, a, b, tol):
    """max |a-b| against tol * max|b|; returns ok"""
    d = float(np.max(np.abs(a - b))) if a.size else 0.0
    s = float(np.max(np.abs(b))) if b.size else 0.0
    ok = d <= tol * max(s, 1e-30)
    print(f"  {name:8s} max abs diff {d:.3g}  scale {s:.3g}  tol {tol:g} x scale  "
          f"{'ok' if ok else 'MISMATCH'}", file=sys.stderr)
    return ok


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tier", required=True, choices=DIMS)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--io", required=True)
    ap.add_argument("--nbtf-json", help="file with nbtf's bench JSON line for the ratio")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=65536)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()

    torch.set_num_threads(a.threads)
    H, B = DIMS[a.tier]
    net = Decoder(H, B).float()
    p = np.fromfile(a.weights, dtype=np.float32)
    used = net.load_flat(p)
    if used != p.size:
        sys.exit(f"torch_ref: {a.weights} has {p.size} floats, tier {a.tier} needs {used}")
    io = np.fromfile(a.io, dtype=np.float32)
    n = (io.size - used) // (14 + 3 + 14)
    if n * 31 + used != io.size:
        sys.exit(f"torch_ref: {a.io}: size does not match tier {a.tier}")
    inp, z, dinp, dp = np.split(io, np.cumsum([n * 14, n * 3, n * 14]))
    inp, z, dinp = inp.reshape(n, 14), z.reshape(n, 3), dinp.reshape(n, 14)

    # same outputs and gradients (L = sum z) for the same weights
    x = torch.from_numpy(inp.copy()).requires_grad_(True)
    net.zero_grad()
    zt = net(x)
    zt.sum().backward()
    ok = report("z", z, zt.detach().numpy(), 1e-5)
    ok &= report("dinp", dinp, x.grad.numpy(), 1e-4)
    ok &= report("dparams", dp, net.flat_grad().numpy(), 1e-4)

    # timings at the same batch and thread count
    rng = np.random.default_rng(1)
    X = torch.from_numpy(rng.uniform(-1, 1, (a.batch, 14)).astype(np.float32))
    tgt = torch.full((a.batch, 3), 0.5)

    def fwd():
        with torch.no_grad():
            net(X)

    def step(train):
        for q in net.parameters():
            q.requires_grad_(train)
            q.grad = None
        xi = X.clone().requires_grad_(True)
        out = net(xi)
        (0.5 * ((out - tgt) ** 2).sum()).backward()

    tf = median_time(fwd, a.reps)
    tfit = median_time(lambda: step(False), a.reps)
    ttr = median_time(lambda: step(True), a.reps)
    res = {"bench": "torch_ref", "tier": a.tier, "threads": a.threads, "batch": a.batch,
           "torch": torch.__version__, "outputs_match": bool(ok),
           "torch_fwd_qps": round(a.batch / tf), "torch_fit_qps": round(a.batch / tfit),
           "torch_train_qps": round(a.batch / ttr)}
    if a.nbtf_json:
        with open(a.nbtf_json) as f:
            nb = json.loads(f.readline())
        res.update({"nbtf_isa": nb["isa"], "nbtf_fwd_qps": nb["fwd_qps"],
                    "nbtf_fit_qps": nb["fit_qps"], "nbtf_train_qps": nb["train_qps"],
                    "ratio_fwd": round(nb["fwd_qps"] * tf / a.batch, 1),
                    "ratio_fit": round(nb["fit_qps"] * tfit / a.batch, 1),
                    "ratio_train": round(nb["train_qps"] * ttr / a.batch, 1)})
    print(json.dumps(res))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
