"""The Q-network on the shapes refdop runs, against PyTorch and against the old BLAS path.

    python benchmarks/bench_qnet.py [--threads 1 2] [--quick]

Shapes (conv 3x3 pad 1, 8 filters -> max-pool 2x2 -> dense 64 ReLU -> dense A, float32):
nav 3x16x16 with A = 125, fetch 3x32x32 with A = 10, handover 3x32x32 with A = 25.

    train     one step of Eq. 1 at B = 32: the targets' forward on s', the forward and
              backward on s, one Adam step (QNetwork.td_loss_and_grads + Adam.step)
    forward   Q(s, .) for B = 1, 32, 256 rows (QNetwork.q_values)
    q_update  nav, 20 passes over 400 transitions at B = 32 (refdop.nn.train.q_update,
              260 steps), with the kernels ("new") and with the old path ("old": the
              BLAS formulation of refdop/nn/fused.py and the NumPy Adam, step_reference)

NumPy (new and old, each measurement taken for both back to back) and torch run in
separate subprocesses with OMP/OPENBLAS/MKL_NUM_THREADS (and torch.set_num_threads) set
to the thread count, so that thread pools do not meet. The kernels use no threads; the
count matters to OpenBLAS (the old path, NumPy) and torch.
torch "default" is NCHW with torch.optim.Adam() and a no_grad forward; "best" is the
fastest of NCHW / channels_last x Adam foreach / fused, and inference_mode forwards.
Times: the minimum over short blocks of the mean time per call, then over --rounds
alternating runs (the estimate least disturbed by other processes on a shared machine;
the load average is printed first). GFLOP/s counts the dense formulas' multiply-adds
(FLOPS below), against the machine's peak measured as a 2048^3 float32 NumPy matmul.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SHAPES = {"nav": ((3, 16, 16), 125), "fetch": ((3, 32, 32), 10), "handover": ((3, 32, 32), 25)}
FORWARD_B = (1, 32, 256)
TRAIN_B, FILTERS, HIDDEN, GAMMA, LR = 32, 8, 64, 0.95, 3e-3


def flops(shape, A: int, B: int) -> dict[str, float]:
    """Multiply-adds x 2 of the dense formulas: a forward, and a train step (two forwards,
    one backward without the input gradient)."""
    C, H, W = shape
    conv, fc1, fc2 = FILTERS * C * 9 * H * W, HIDDEN * FILTERS * (H // 2) * (W // 2), A * HIDDEN
    fwd = 2 * (conv + fc1 + fc2)
    bwd = 2 * (conv + 2 * fc1 + 2 * fc2)
    return {"forward": fwd * B, "train": (2 * fwd + bwd) * B}


def _time(fn, quick: bool) -> float:
    """Minimum over short blocks of the mean time per call, in ms (after a warm-up)."""
    for _ in range(3):
        fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-6)
    per_block = max(1, int(0.02 / once))
    best = float("inf")
    for _ in range(5 if quick else 25):
        t0 = time.perf_counter()
        for _ in range(per_block):
            fn()
        best = min(best, (time.perf_counter() - t0) / per_block * 1e3)
    return best


def _inputs(shape, A: int, B: int):
    import numpy as np

    rng = np.random.default_rng(B)
    obs = rng.integers(0, 256, (B, *shape), dtype=np.uint8).astype(np.float32) / 255
    nxt = rng.integers(0, 256, (B, *shape), dtype=np.uint8).astype(np.float32) / 255
    return obs, nxt, rng.integers(0, A, B), rng.random(B), rng.random(B) < 0.1


def _old_path(net, opt):
    """The network and optimiser as they ran before the kernels: FusedQNet (BLAS) for
    both passes, plain dicts (no flat buffer), and the NumPy Adam."""
    from refdop.nn.fused import FusedQNet
    from refdop.nn.qnet import KERNEL, PAD

    args = (net.obs_shape, net.conv_filters, KERNEL, net.conv_stride, PAD, net.dtype)
    net._infer, net._train = FusedQNet(*args), FusedQNet(*args)
    net._params = dict(net._params)
    opt.params = net._params
    opt.m, opt.v, opt._flat = dict(opt.m), dict(opt.v), None
    opt.step = opt.step_reference


def _nav_dataset(n: int = 400):
    """n transitions between random nav states, with nav's images (the network's cost
    depends on the images' shape only; random rewards and 5% terminal)."""
    import numpy as np

    import sims
    from refdop.agent.dataset import Dataset

    sim = sims.make("nav")
    rng = np.random.default_rng(0)
    ds = Dataset(sim.obs_shape, sim.state_shape, sim.state_dtype)
    s, nxt = (np.array([sim.reset(rng) for _ in range(n)]) for _ in range(2))
    ds.add_batch(s, sim.observe_batch_u8(s), rng.integers(0, sim.n_actions, n), rng.random(n),
                 nxt, sim.observe_batch_u8(nxt), rng.random(n) < 0.05)
    return ds


def worker_numpy(quick: bool) -> dict:
    """The kernels ("new.*") and the old path ("old.*"), each measurement taken for both
    back to back, so that a busy machine slows both alike."""
    import numpy as np

    from refdop.nn import Adam, QNetwork
    from refdop.nn.batch import Batch
    from refdop.nn.train import q_update

    def build(shape, A, old):
        net = QNetwork(obs_shape=shape, n_actions=A, conv_filters=FILTERS, hidden=HIDDEN,
                       rng=np.random.default_rng(0))
        opt = Adam(net.params, lr=LR)
        if old:
            _old_path(net, opt)
        return net, opt

    out = {}
    for task, (shape, A) in SHAPES.items():
        obs, nxt, a, r, term = _inputs(shape, A, TRAIN_B)
        batch = Batch(obs=obs, actions=a, rewards=r, next_obs=nxt, terminals=term)
        for path in ("new", "old"):
            net, opt = build(shape, A, path == "old")

            def train(net=net, opt=opt, batch=batch):
                opt.step(net.td_loss_and_grads(batch, GAMMA)[1])

            out[f"{path}.{task}.train"] = _time(train, quick)
            for B in FORWARD_B:
                x = _inputs(shape, A, B)[0]
                out[f"{path}.{task}.forward.{B}"] = _time(lambda net=net, x=x: net.q_values(x),
                                                          quick)
    ds = _nav_dataset()
    nets = {path: build(*SHAPES["nav"], path == "old") for path in ("new", "old")}
    for path, (net, opt) in nets.items():
        q_update(net, opt, ds, gamma=GAMMA, batch_size=TRAIN_B, passes=1,
                 rng=np.random.default_rng(1), iteration=0)  # warm-up (and compilation)
        out[f"{path}.q_update"] = float("inf")
    for _ in range(1 if quick else 3):
        for path, (net, opt) in nets.items():
            t0 = time.perf_counter()
            q_update(net, opt, ds, gamma=GAMMA, batch_size=TRAIN_B, passes=20,
                     rng=np.random.default_rng(1), iteration=1)
            out[f"{path}.q_update"] = min(out[f"{path}.q_update"],
                                          (time.perf_counter() - t0) * 1e3)
    return out


def worker_torch(quick: bool, threads: int) -> dict:
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)

    def build(shape, A, layout):
        C, H, W = shape
        model = torch.nn.Sequential(
            torch.nn.Conv2d(C, FILTERS, 3, padding=1), torch.nn.MaxPool2d(2),
            torch.nn.Flatten(), torch.nn.Linear(FILTERS * (H // 2) * (W // 2), HIDDEN),
            torch.nn.ReLU(), torch.nn.Linear(HIDDEN, A))
        return model.to(memory_format=layout) if layout is not None else model

    def tensors(shape, A, B, layout):
        obs, nxt, a, r, term = _inputs(shape, A, B)
        obs, nxt = torch.from_numpy(obs), torch.from_numpy(nxt)
        if layout is not None:
            obs, nxt = obs.to(memory_format=layout), nxt.to(memory_format=layout)
        return obs, nxt, torch.from_numpy(a), torch.from_numpy(r).float(), torch.from_numpy(term)

    def train_fn(model, opt, obs, nxt, a, r, term):
        def step():
            with torch.no_grad():
                best = model(nxt).max(dim=1).values
                y = torch.where(term, r / (1 - GAMMA), r + GAMMA * best)
            q = model(obs).gather(1, a[:, None]).squeeze(1)
            loss = 0.5 * ((q - y) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return step

    def forward_fn(model, x, ctx):
        def fwd():
            with ctx():
                model(x)
        return fwd

    out = {"_version": torch.__version__}
    layouts = {"nchw": None, "channels_last": torch.channels_last}
    for task, (shape, A) in SHAPES.items():
        model = build(shape, A, None)
        opt = torch.optim.Adam(model.parameters(), lr=LR)
        out[f"{task}.train.default"] = _time(
            train_fn(model, opt, *tensors(shape, A, TRAIN_B, None)), quick)
        best = (float("inf"), "")
        for lname, layout in layouts.items():
            for oname in ("foreach", "fused"):
                model = build(shape, A, layout)
                opt = torch.optim.Adam(model.parameters(), lr=LR, **{oname: True})
                t = _time(train_fn(model, opt, *tensors(shape, A, TRAIN_B, layout)), quick)
                best = min(best, (t, f"{lname}+{oname}"))
        out[f"{task}.train.best"], out[f"{task}.train.best_cfg"] = best
        for B in FORWARD_B:
            model = build(shape, A, None)
            x = tensors(shape, A, B, None)[0]
            out[f"{task}.forward.{B}.default"] = _time(forward_fn(model, x, torch.no_grad),
                                                      quick)
            best = (float("inf"), "")
            for lname, layout in layouts.items():
                model = build(shape, A, layout)
                x = tensors(shape, A, B, layout)[0]
                for cname, ctx in (("no_grad", torch.no_grad),
                                   ("inference_mode", torch.inference_mode)):
                    t = _time(forward_fn(model, x, ctx), quick)
                    best = min(best, (t, f"{lname}+{cname}"))
            out[f"{task}.forward.{B}.best"], out[f"{task}.forward.{B}.best_cfg"] = best
    return out


def worker_peak(quick: bool) -> dict:
    import numpy as np

    n = 1024 if quick else 2048
    a = np.random.default_rng(0).random((n, n), dtype=np.float32)
    b = a.T.copy()
    best = _time(lambda: a @ b, True)
    return {"peak_gflops": 2 * n ** 3 / best / 1e6}


def run_worker(which: str, threads: int, quick: bool) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), OPENBLAS_NUM_THREADS=str(threads),
               MKL_NUM_THREADS=str(threads))
    cmd = [sys.executable, __file__, "--worker", which, "--threads", str(threads)]
    if quick:
        cmd.append("--quick")
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        sys.exit(f"{which} worker failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _merge(runs: list[dict]) -> dict:
    """Entry-wise minimum over rounds (a "*_cfg" entry follows its time)."""
    out = dict(runs[0])
    for key in runs[0]:
        if key.startswith("_") or key.endswith("_cfg"):
            continue
        best = min(runs, key=lambda r, k=key: r[key])
        out[key] = best[key]
        if f"{key}_cfg" in best:
            out[f"{key}_cfg"] = best[f"{key}_cfg"]
    return out


def report(threads: int, new: dict, old: dict, th: dict, peak: float) -> list[str]:
    """Print one thread count's tables; return the targets missed."""
    missed = []
    print(f"\n== {threads} thread(s): times in ms; machine peak {peak:.1f} GFLOP/s "
          f"(2048^3 float32 matmul, {threads} thread(s), best of the rounds)")
    print(f"{'train B=32':>14} | {'new':>7} {'old':>7} {'new/old':>7} | {'torch':>7} "
          f"{'best':>7} {'/dflt':>6} {'/best':>6} | {'GFLOP/s':>7} {'% peak':>6} | torch best")
    for task, (shape, A) in SHAPES.items():
        n, o = new[f"{task}.train"], old[f"{task}.train"]
        d, b = th[f"{task}.train.default"], th[f"{task}.train.best"]
        gf = flops(shape, A, TRAIN_B)["train"] / n / 1e6
        print(f"{task:>14} | {n:7.3f} {o:7.3f} {n / o:7.2f} | {d:7.3f} {b:7.3f} {n / d:6.2f} "
              f"{n / b:6.2f} | {gf:7.1f} {100 * gf / peak:6.1f} | "
              f"{th[f'{task}.train.best_cfg']}")
        if n > 0.5 * d or n > 0.8 * b:
            missed.append(f"train {task} ({threads} threads)")
    print(f"{'forward':>14} | {'new':>7} {'old':>7} {'new/old':>7} | {'torch':>7} "
          f"{'best':>7} {'/dflt':>6} {'/best':>6} | {'GFLOP/s':>7} {'% peak':>6} | torch best")
    for task, (shape, A) in SHAPES.items():
        for B in FORWARD_B:
            k = f"{task}.forward.{B}"
            n, o, d, b = new[k], old[k], th[f"{k}.default"], th[f"{k}.best"]
            gf = flops(shape, A, B)["forward"] / n / 1e6
            print(f"{task + ' B=' + str(B):>14} | {n:7.3f} {o:7.3f} {n / o:7.2f} | {d:7.3f} "
                  f"{b:7.3f} {n / d:6.2f} {n / b:6.2f} | {gf:7.1f} {100 * gf / peak:6.1f} | "
                  f"{th[f'{k}.best_cfg']}")
            if B in (1, 32) and n > 0.5 * b:
                missed.append(f"forward {task} B={B} ({threads} threads)")
    n, o = new["q_update"], old["q_update"]
    print(f"q_update (nav, 20 passes over 400 transitions, B=32, 260 steps): new {n:.0f} ms, "
          f"old {o:.0f} ms, new/old {n / o:.2f} ({1e3 * n / 260:.0f} us a step)")
    return missed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--quick", action="store_true", help="fewer, shorter timing blocks")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs of each worker")
    ap.add_argument("--worker", choices=("numpy", "torch", "peak"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        t = args.threads[0]
        out = {"numpy": lambda: worker_numpy(args.quick),
               "torch": lambda: worker_torch(args.quick, t),
               "peak": lambda: worker_peak(args.quick)}[args.worker]()
        print(json.dumps(out))
        return

    import numpy as np

    with open("/proc/loadavg") as f:
        load = f.read().split()[0]
    print(f"load average before the run: {load} (on {os.cpu_count()} CPUs); numpy "
          f"{np.__version__}")
    print("nominal MFLOP (dense formulas): " + ", ".join(
        f"{task} train {flops(s, A, TRAIN_B)['train'] / 1e6:.1f}" for task, (s, A) in
        SHAPES.items()))
    missed = []
    for threads in args.threads:
        runs = {w: [] for w in ("numpy", "torch", "peak")}
        for _ in range(args.rounds):
            for w in runs:
                runs[w].append(run_worker(w, threads, args.quick))
        peak = max(r["peak_gflops"] for r in runs["peak"])
        npy, th = _merge(runs["numpy"]), _merge(runs["torch"])
        if threads == args.threads[0]:
            print(f"torch {th['_version']}")
        new = {k[4:]: v for k, v in npy.items() if k.startswith("new.")}
        old = {k[4:]: v for k, v in npy.items() if k.startswith("old.")}
        missed += report(threads, new, old, th, peak)
    print("\nnew = QNetwork's Numba kernels; old = the BLAS path (fused.py) and NumPy Adam;"
          " /dflt, /best = new / torch.\nTargets: train /dflt <= 0.5 and /best <= 0.8; "
          "forward /best <= 0.5 at B = 1 and 32.")
    print("all targets met" if not missed else "MISSED: " + "; ".join(missed))


if __name__ == "__main__":
    main()
