"""NumPy Q-network against PyTorch: forward and full train step, side by side.

    /tmp/venv/bin/python benchmarks/bench_qnet.py [--threads 2] [--quick]

Each framework runs in its own subprocess (OpenBLAS's and torch's thread pools slow
each other down inside one process) with OMP/OPENBLAS/MKL_NUM_THREADS and
torch.set_num_threads set to the same count. Same layers and sizes (Sec. 3.1:
conv 3x3 pad 1 with 8 filters -> max-pool 2x2 -> dense 64 ReLU -> dense 125; stride 2
on 64x64, as refdop's default), float32, 125 actions.

    forward     Q(s, .) of a batch (numpy: QNetwork.q_values; torch: no_grad / inference_mode)
    train step  Eq. 1 on one mini-batch (target forward on s', forward on s, backward)
                + one Adam step (numpy: td_loss_and_grads + Adam.step)

torch is timed twice: "default" (NCHW, torch.optim.Adam with default arguments,
no_grad forward) and "fastest" (the best of NCHW / channels_last with Adam
fused=True / foreach=True, inference_mode forward), picked per row.
Times are in milliseconds: the per-call mean over a block of calls (about 30 ms), then
the minimum over 20 blocks and over --rounds alternating runs of the two workers. The minimum is
the estimate least disturbed by other processes on a shared machine; the load
average is printed first so that a busy machine shows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SIZES = ((1, 32, 32), (1, 64, 64))  # --channels 3 for nav's RGB images
BATCHES = (1, 32, 256)
N_ACTIONS, FILTERS, HIDDEN, GAMMA, LR = 125, 8, 64, 0.8, 1e-3


def _time(fn, quick: bool) -> float:
    """Minimum over many short blocks of the mean time per call, in ms (after a warm-up).

    Short blocks give the minimum more chances to land in a quiet moment of a shared
    machine; both workers use the same blocks.
    """
    for _ in range(5):
        fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-6)
    per_block = max(1, int(0.03 / once))
    blocks = []
    for _ in range(6 if quick else 20):
        t0 = time.perf_counter()
        for _ in range(per_block):
            fn()
        blocks.append((time.perf_counter() - t0) / per_block * 1e3)
    return min(blocks)


def _inputs(shape, B):
    import numpy as np

    rng = np.random.default_rng(B)
    obs = rng.integers(0, 256, (B, *shape), dtype=np.uint8).astype(np.float32) / 255
    nxt = rng.integers(0, 256, (B, *shape), dtype=np.uint8).astype(np.float32) / 255
    return (obs, nxt, rng.integers(0, N_ACTIONS, B), rng.random(B), rng.random(B) < 0.1)


def worker_numpy(quick: bool) -> dict:
    import numpy as np

    from refdop.agent.dataset import Batch
    from refdop.nn import Adam, QNetwork

    out = {}
    for shape in SIZES:
        for B in BATCHES:
            net = QNetwork(obs_shape=shape, n_actions=N_ACTIONS, conv_filters=FILTERS,
                           hidden=HIDDEN, rng=np.random.default_rng(0))
            opt = Adam(net.params, lr=LR)
            obs, nxt, a, r, term = _inputs(shape, B)
            batch = Batch(obs=obs, actions=a, rewards=r, next_obs=nxt, terminals=term)

            def train(net=net, opt=opt, batch=batch):
                _, grads = net.td_loss_and_grads(batch, GAMMA)
                opt.step(grads)

            out[f"{shape[1]}x{B}"] = {"forward": _time(lambda net=net, obs=obs:
                                                       net.q_values(obs), quick),
                                      "train": _time(train, quick)}
    return out


def worker_torch(quick: bool, threads: int) -> dict:
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)

    def build(shape, layout):
        C, H, W = shape
        stride = 2 if min(H, W) >= 64 else 1
        Ho = (H + 2 - 3) // stride + 1
        model = torch.nn.Sequential(
            torch.nn.Conv2d(C, FILTERS, 3, stride=stride, padding=1), torch.nn.MaxPool2d(2),
            torch.nn.Flatten(), torch.nn.Linear(FILTERS * (Ho // 2) ** 2, HIDDEN),
            torch.nn.ReLU(), torch.nn.Linear(HIDDEN, N_ACTIONS))
        return model.to(memory_format=layout) if layout is not None else model

    def tensors(shape, B, layout):
        obs, nxt, a, r, term = _inputs(shape, B)
        obs, nxt = torch.from_numpy(obs), torch.from_numpy(nxt)
        if layout is not None:
            obs, nxt = obs.to(memory_format=layout), nxt.to(memory_format=layout)
        return (obs, nxt, torch.from_numpy(a), torch.from_numpy(r).float(),
                torch.from_numpy(term))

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

    def forward_fn(model, obs, ctx):
        def fwd():
            with ctx():
                model(obs)
        return fwd

    out = {}
    layouts = {"nchw": None, "channels_last": torch.channels_last}
    for shape in SIZES:
        for B in BATCHES:
            row = {}
            model = build(shape, None)
            obs, nxt, a, r, term = tensors(shape, B, None)
            opt = torch.optim.Adam(model.parameters(), lr=LR)
            row["train_default"] = _time(train_fn(model, opt, obs, nxt, a, r, term), quick)
            row["forward_default"] = _time(forward_fn(model, obs, torch.no_grad), quick)
            best_train, best_fwd = (float("inf"), ""), (float("inf"), "")
            for lname, layout in layouts.items():
                for oname in ("fused", "foreach"):
                    model = build(shape, layout)
                    ts = tensors(shape, B, layout)
                    opt = torch.optim.Adam(model.parameters(), lr=LR, **{oname: True})
                    t = _time(train_fn(model, opt, *ts), quick)
                    best_train = min(best_train, (t, f"{lname}+{oname}"))
                t = _time(forward_fn(model, ts[0], torch.inference_mode), quick)
                best_fwd = min(best_fwd, (t, lname))
            row["train_fastest"], row["train_fastest_cfg"] = best_train
            row["forward_fastest"], row["forward_fastest_cfg"] = best_fwd
            out[f"{shape[1]}x{B}"] = row
    out["_version"] = torch.__version__
    return out


def run_worker(which: str, threads: int, quick: bool, channels: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), OPENBLAS_NUM_THREADS=str(threads),
               MKL_NUM_THREADS=str(threads))
    cmd = [sys.executable, __file__, "--worker", which, "--threads", str(threads),
           "--channels", str(channels)]
    if quick:
        cmd.append("--quick")
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        sys.exit(f"{which} worker failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _merge(runs: list[dict]) -> dict:
    """Entry-wise minimum over rounds (a "*_cfg" entry follows its time)."""
    out = {}
    for key in runs[0]:
        if key.startswith("_"):
            out[key] = runs[0][key]
            continue
        row = {}
        for name in runs[0][key]:
            if name.endswith("_cfg"):
                continue
            best = min(range(len(runs)), key=lambda r, n=name: runs[r][key][n])
            row[name] = runs[best][key][name]
            if f"{name}_cfg" in runs[best][key]:
                row[f"{name}_cfg"] = runs[best][key][f"{name}_cfg"]
        out[key] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="fewer, shorter timing blocks")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs of each worker")
    ap.add_argument("--channels", type=int, default=1, help="image channels (nav is RGB: 3)")
    ap.add_argument("--worker", choices=("numpy", "torch"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    global SIZES
    SIZES = tuple((args.channels, h, w) for _, h, w in SIZES)
    if args.worker == "numpy":
        print(json.dumps(worker_numpy(args.quick)))
        return
    if args.worker == "torch":
        print(json.dumps(worker_torch(args.quick, args.threads)))
        return

    import numpy as np

    from refdop.agent.dataset import Dataset

    with open("/proc/loadavg") as f:
        load = f.read().split()[0]
    print(f"load average before the run: {load} (on {os.cpu_count()} CPUs)")
    npy_runs, tch_runs = [], []
    for _ in range(args.rounds):
        npy_runs.append(run_worker("numpy", args.threads, args.quick, args.channels))
        tch_runs.append(run_worker("torch", args.threads, args.quick, args.channels))
    npy, tch = _merge(npy_runs), _merge(tch_runs)
    print(f"numpy {np.__version__}, torch {tch.pop('_version')}, {args.threads} threads, "
          f"float32, {args.channels}-channel images, {N_ACTIONS} actions, "
          f"conv {FILTERS}x3x3 -> pool -> {HIDDEN} -> "
          f"{N_ACTIONS}; times in ms (min over blocks and {args.rounds} rounds)\n")
    head = (f"{'input':>6} {'B':>4} | {'np fwd':>7} {'th fwd':>7} {'th best':>7} {'ratio':>6} |"
            f" {'np train':>8} {'th dflt':>8} {'th best':>8} {'/dflt':>6} {'/best':>6} | "
            f"torch best train / fwd")
    print(head)
    print("-" * len(head))
    for shape in SIZES:
        for B in BATCHES:
            key = f"{shape[1]}x{B}"
            n, t = npy[key], tch[key]
            fwd_best = min(t["forward_default"], t["forward_fastest"])
            print(f"{shape[1]}x{shape[2]:<3} {B:>4} | {n['forward']:7.3f} "
                  f"{t['forward_default']:7.3f} {t['forward_fastest']:7.3f} "
                  f"{n['forward'] / fwd_best:6.2f} | {n['train']:8.3f} {t['train_default']:8.3f}"
                  f" {t['train_fastest']:8.3f} {n['train'] / t['train_default']:6.2f} "
                  f"{n['train'] / t['train_fastest']:6.2f} | {t['train_fastest_cfg']} / "
                  f"{t['forward_fastest_cfg']}")
    print("\nratio = numpy fwd / the faster torch fwd; /dflt, /best = numpy train / torch train."
          "\nTargets (32x32, B = 1 and 32): train /dflt <= 0.5, /best <= 0.8, fwd ratio <= 0.5.")
    for B in (1, 32):
        n, t = npy[f"32x{B}"], tch[f"32x{B}"]
        fwd_best = min(t["forward_default"], t["forward_fastest"])
        ok = (n["train"] <= 0.5 * t["train_default"] and n["train"] <= 0.8 * t["train_fastest"]
              and n["forward"] <= 0.5 * fwd_best)
        print(f"  32x32 B={B}: {'met' if ok else 'MISSED'}")
    for shape in ((1, 32, 32), (3, 32, 32), (1, 64, 64), (3, 64, 64)):
        ds = Dataset(shape, (6,), np.int64)
        print(f"dataset memory per transition, {shape} images + int64[6] states: "
              f"{ds.memory_per_transition()} bytes")


if __name__ == "__main__":
    main()
