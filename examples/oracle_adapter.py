"""An independent implementation checked against refdop's oracle: a template to copy.

It re-derives from the paper and docs/spec/ (never importing refdop) Eq. 2, Eq. 3, the
TD target of Eq. 1, Adam, nav's and fetch's steps,
nav's images, the Q-network's forward pass and gradients, and one UPDATE pass. It
reads the vectors' inputs, writes its outputs as an oracle results directory, and
leaves the judging to the checker:

    refdop-oracle export vectors
    python examples/oracle_adapter.py vectors --out results
    refdop-oracle check vectors --results results --select "$(python \\
        examples/oracle_adapter.py --cases)"

Plain Python, except the network (numpy arrays, float64 throughout) and the .npy I/O.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import pathlib
import sys

import numpy as np

CASES = "sim.nav.*,sim.fetch.[!v]*,obs.nav*,td,adam,eq2,eq3,nn,update"  # for --select
SCHEMA_VERSION = 2  # the oracle schema this adapter was written against


# --- Eq. 2: the admissible set -----------------------------------------------------------------
def admissible(q, lam, eps, mode, u_extra, u_pick):
    """A~ = {a : Q(a) >= lam max Q (+ eps in 'offset' mode)} U argmax Q; in 'probability'
    mode, if u_extra < eps, one more action from outside, picked by u_pick."""
    top = max(q)
    threshold = lam * top + eps if mode == "offset" else lam * top
    mask = [v >= threshold or v == top for v in q]
    if mode == "probability" and u_extra < eps:
        outside = [a for a, m in enumerate(mask) if not m]
        if outside:
            mask[outside[min(int(u_pick * len(outside)), len(outside) - 1)]] = True
    return mask


# --- Eq. 3: the optimistic score and the selection ---------------------------------------------
def value_term(values, eta, a, mean):
    """Q(s, a) for DOP; the mean backed-up return (0 while unvisited) for the UCT baselines."""
    if not mean:
        return values[a]
    return values[a] / eta[a] if eta[a] > 0 else 0.0


def scores(values, eta, cand, C, mean):
    """value(a) + C sqrt(log(sum eta) / eta(a)); +inf unvisited, -inf outside the set."""
    total = sum(eta)
    out = []
    for a in range(len(values)):
        if not cand[a]:
            out.append(-math.inf)
        elif eta[a] == 0:
            out.append(math.inf)
        else:
            out.append(value_term(values, eta, a, mean)
                       + C * math.sqrt(math.log(total) / eta[a]))
    return out


def select(values, eta, cand, C, u, mean):
    """argmax of the scores; ties by the value term, then the floor(u n)-th of n tied."""
    sc = scores(values, eta, cand, C, mean)
    tied = [a for a in range(len(sc)) if sc[a] == max(sc)]
    top = max(value_term(values, eta, a, mean) for a in tied)
    tied = [a for a in tied if value_term(values, eta, a, mean) == top]
    return tied[min(int(u * len(tied)), len(tied) - 1)]


# --- Eq. 1's target, and Adam (Kingma & Ba 2015, Algorithm 1) ----------------------------------
def td_target(r, terminal, next_q, gamma, mode):
    """r + gamma max Q(s', .); at a terminal s', r / (1 - gamma) (absorbing) or r (mask)."""
    if terminal:
        return r / (1.0 - gamma) if mode == "absorbing" else r
    return r + gamma * max(next_q)


def adam_step(theta, g, m, v, t, lr, b1, b2, eps):
    """One update of flat lists theta, m, v in place with gradient g at step t."""
    for i in range(len(theta)):
        m[i] = b1 * m[i] + (1 - b1) * g[i]
        v[i] = b2 * v[i] + (1 - b2) * g[i] * g[i]
        m_hat = m[i] / (1 - b1 ** t)
        v_hat = v[i] / (1 - b2 ** t)
        theta[i] -= lr * m_hat / (math.sqrt(v_hat) + eps)


def clip_scale(grads, clip):
    """Global-norm clipping: g <- g * clip / ||g|| when ||g|| > clip > 0."""
    norm = math.sqrt(sum(x * x for g in grads for x in g))
    return clip / norm if clip > 0 and norm > clip else 1.0


def adam_run(theta, grad_seq, p):
    """Adam over a sequence of gradient dicts; theta {name: array} updated in place.
    Returns the trajectory [{name: array}] and the final m, v."""
    m = {k: [0.0] * a.size for k, a in theta.items()}
    v = {k: [0.0] * a.size for k, a in theta.items()}
    traj = []
    for t, grads in enumerate(grad_seq, start=1):
        g = {k: grads[k].ravel().tolist() for k in theta}
        s = clip_scale(list(g.values()), p["grad_clip"])
        for k, a in theta.items():
            flat = a.ravel().tolist()
            adam_step(flat, [s * x for x in g[k]], m[k], v[k], t, p["lr"], p["beta1"],
                      p["beta2"], p["eps"])
            a[...] = np.array(flat).reshape(a.shape)
        traj.append({k: a.copy() for k, a in theta.items()})
    return traj, m, v


# --- nav (Sec. 4.2; docs/spec/nav.md) ----------------------------------------------------------
def nav_move(cell, m):
    r, c = divmod(cell, 4)
    r, c = {0: (r, c), 1: (r - 1, c), 2: (r + 1, c), 3: (r, c + 1), 4: (r, c - 1)}[m]
    return cell if not (0 <= r < 4 and 0 <= c < 4) else 4 * r + c


def nav_resolve(p, d):
    """In rounds, every robot in a conflict (a shared or swapped square) goes back, all at
    once, until no conflict is left."""
    while True:
        back = [i for i in range(3) if d[i] != p[i] and any(
            d[i] == d[j] or (d[i] == p[j] and d[j] == p[i]) for j in range(3) if j != i)]
        if not back:
            return d
        d = [p[i] if i in back else d[i] for i in range(3)]


def nav_step(state, a, u0, u1, noise):
    """(s', r, terminal, key): noise replaces a; moves; collisions; r = 1 - D(s') / 18."""
    if u0 < noise:
        a = min(int(u1 * 125), 124)
    p, g = list(state[:3]), list(state[3:])
    d = nav_resolve(p, [nav_move(p[j], (a // 5 ** j) % 5) for j in range(3)])
    dist = sum(abs(x // 4 - y // 4) + abs(x % 4 - y % 4) for x, y in zip(d, g, strict=True))
    return d + g, 1.0 - dist / 18.0, dist == 0, nav_key(d + g)


def nav_key(s):
    return s[0] + 16 * s[1] + 256 * s[2] + 4096 * (s[3] + 16 * s[4] + 256 * s[5])


DISC = {4: ["....", "..#.", ".###", "..#."],
        8: ["........", "...###..", "..#####.", ".#######", ".#######", ".#######", "..#####.",
            "...###.."]}


def nav_image(s, size):
    """uint8 [3, size, size]: channel j alone holds target j's cell border and robot j's disc
    (255 on 0), so no robot covers another's target."""
    img, c = np.zeros((3, size, size), np.uint8), size // 4
    ring = np.ones((c, c), bool)
    ring[1:-1, 1:-1] = False
    disc = np.array([[ch == "#" for ch in row] for row in DISC[c]])
    for shape, cells in ((ring, s[3:]), (disc, s[:3])):
        for j, cell in enumerate(cells):
            r, col = divmod(cell, 4)
            img[j, r * c:(r + 1) * c, col * c:(col + 1) * c][shape] = 255
    return img


# --- fetch (Sec. 4.3; docs/spec/fetch.md) ------------------------------------------------------
AXIS, DELTA = (2, 2, 0, 0, 1, 1, 3, 3, 4, 4), (1, -1, 1, -1, -1, 1, 1, -1, 1, -1)
DIMS, ORIGIN, STEP, ANGLE = (15, 13, 12, 9, 9), (0.20, -0.30, 0.05), 0.05, math.radians(15.0)


def fetch_step(s, a, u0, u1, p, valid):
    if u0 < p["noise"]:
        a = min(int(u1 * 10), 9)
    n, j = list(s), AXIS[a]
    if 0 <= s[j] + DELTA[a] < DIMS[j]:
        n[j] = s[j] + DELTA[a]
        if not valid[n[0], n[1], n[2], n[3]]:
            n[j] = s[j]
    x, y, z, ph, ps = n
    (gx, gy, gz), (px, py, _, h) = p["target"], p["plant"]
    pos = [ORIGIN[i] + STEP * n[i] for i in range(3)]
    dt = math.sqrt(sum((c - t) ** 2 for c, t in zip(pos, (gx, gy, gz), strict=True)))
    do = math.sqrt(sum((c - t) ** 2 for c, t in zip(pos, (px, py, h / 2), strict=True)))
    phi, psi = abs(ph - 4) * ANGLE, abs(ps - 4) * ANGLE
    r = (0.55 / (1 + dt / 0.1) + 0.15 * min(1.0, do / 0.4) + 0.15 / (1 + phi / ANGLE)
         + 0.15 / (1 + psi / ANGLE))
    key = (((x * 13 + y) * 12 + z) * 9 + ph) * 9 + ps
    return n, r, dt <= STEP / 2 and phi <= ANGLE / 2 and psi <= ANGLE / 2, key


# --- the Q-network (Sec. 3.1; docs/spec/network.md), numpy, float64 ----------------------------
def to_input(u8):
    """The network's input: float32(u8) / float32(255), widened to float64."""
    return (u8.astype(np.float32) / np.float32(255)).astype(np.float64)


def forward(w, x, s):
    """conv 3x3 pad 1 stride s -> max-pool 2x2 (first maximum) -> dense ReLU -> dense."""
    B, C, H, W = x.shape
    Ho, Wo = (H - 1) // s + 1, (W - 1) // s + 1
    xp = np.pad(x, ((0, 0), (0, 0), (1, 1), (1, 1)))
    cols = np.stack([xp[:, :, u:u + s * (Ho - 1) + 1:s, v:v + s * (Wo - 1) + 1:s]
                     for u in range(3) for v in range(3)], 2)  # (B, C, 9, Ho, Wo)
    F = w["conv.w"].shape[0]
    conv = np.einsum("bckij,fck->bfij", cols, w["conv.w"].reshape(F, C, 9))
    conv += w["conv.b"][:, None, None]
    Hp, Wp = Ho // 2, Wo // 2
    win = (conv[:, :, :2 * Hp, :2 * Wp].reshape(B, F, Hp, 2, Wp, 2).transpose(0, 1, 2, 4, 3, 5)
           .reshape(B, F, Hp, Wp, 4))
    arg = win.argmax(-1)  # the first maximum in (0,0), (0,1), (1,0), (1,1) order
    pool = np.take_along_axis(win, arg[..., None], -1)[..., 0]
    feat = pool.reshape(B, -1)  # (f, i, j) order
    z = feat @ w["fc1.w"].T + w["fc1.b"]
    h = np.maximum(z, 0.0)
    q = h @ w["fc2.w"].T + w["fc2.b"]
    return q, {"conv": conv, "pool": pool, "hidden": h, "z": z, "feat": feat, "arg": arg,
               "cols": cols}


def grads(w, x, actions, y, s):
    """L = 1/(2B) sum_b (Q(s_b, a_b) - y_b)^2 and dL/dw, by hand."""
    q, c = forward(w, x, s)
    B, rows = len(y), np.arange(len(y))
    diff = q[rows, actions] - y
    dq = np.zeros_like(q)
    dq[rows, actions] = diff / B
    dz = (dq @ w["fc2.w"]) * (c["z"] > 0)  # ReLU'(0) = 0
    dwin = np.zeros(c["arg"].shape + (4,))
    np.put_along_axis(dwin, c["arg"][..., None], (dz @ w["fc1.w"]).reshape(c["pool"].shape)[
        ..., None], -1)
    Bc, F, Hp, Wp, _ = dwin.shape
    dconv = np.zeros_like(c["conv"])
    dconv[:, :, :2 * Hp, :2 * Wp] = (dwin.reshape(Bc, F, Hp, Wp, 2, 2).transpose(0, 1, 2, 4, 3, 5)
                                     .reshape(Bc, F, 2 * Hp, 2 * Wp))
    gw = np.einsum("bfij,bckij->fck", dconv, c["cols"]).reshape(w["conv.w"].shape)
    return float(diff @ diff) / (2 * B), {
        "conv.w": gw, "conv.b": dconv.sum((0, 2, 3)), "fc1.w": dz.T @ c["feat"],
        "fc1.b": dz.sum(0), "fc2.w": dq.T @ c["hidden"], "fc2.b": dq.sum(0)}


PARAMS = ("conv.w", "conv.b", "fc1.w", "fc1.b", "fc2.w", "fc2.b")
DATASET = ("states", "obs_u8", "actions", "rewards", "next_states", "next_obs_u8", "terminals")


# --- the cases ---------------------------------------------------------------------------------
def solve_eq2(x, p):
    rows = zip(x["q"].tolist(), x["lam"].tolist(), x["eps_A"].tolist(), x["u_extra"].tolist(),
               x["u_pick"].tolist(), strict=True)
    return {"mask": np.array([admissible(q, lam, eps, p["mode"], ue, up)
                              for q, lam, eps, ue, up in rows], bool).reshape(x["q"].shape)}


def solve_eq3(x, p):
    mean = p["value"] == "mean"
    sc, act = [], []
    for v, n, c, C, u in zip(x["values"].tolist(), x["eta"].tolist(), x["candidate"].tolist(),
                             x["C"].tolist(), x["u"].tolist(), strict=True):
        sc.append(scores(v, n, c, C, mean))
        act.append(select(v, n, c, C, u, mean))
    return {"scores": np.array(sc).reshape(x["values"].shape), "action": np.array(act)}


def solve_td(x, p):
    return {"y": np.array([td_target(r, t, q, p["gamma"], p["terminal"]) for r, t, q in zip(
        x["rewards"].tolist(), x["terminals"].tolist(), x["next_q"].tolist(), strict=True)])}


def solve_adam(x, p):
    theta = {k[7:]: a.astype(np.float64) for k, a in x.items() if k.startswith("theta0.")}
    seq = [{k: x[f"grads.{k}"][t] for k in theta} for t in range(p["steps"])]
    traj, m, v = adam_run(theta, seq, p)
    out = {f"theta.{k}": np.stack([step[k] for step in traj]) for k in theta}
    for k, a in theta.items():
        out[f"m.{k}"], out[f"v.{k}"] = np.reshape(m[k], a.shape), np.reshape(v[k], a.shape)
    return out


def solve_step(x, p):
    u = x["u"].tolist()
    rows = [nav_step(s, a, u0, u1, p["noise"]) if p["task"] == "nav" else fetch_step(
        s, a, u0, u1, p, x["valid"]) for s, a, (u0, u1) in zip(
        x["states"].tolist(), x["actions"].tolist(), u, strict=True)]
    return {"next_states": np.array([r[0] for r in rows], np.int64),
            "rewards": np.array([r[1] for r in rows]),
            "terminals": np.array([r[2] for r in rows], bool),
            "keys": np.array([r[3] for r in rows], np.int64)}


def solve_observe(x, p):
    states = x["states"].tolist()
    return {"obs_u8": np.stack([nav_image(s, p["obs_size"]) for s in states]),
            "keys": np.array([nav_key(s) for s in states], np.int64)}


def _weights(x, prefix=""):
    return {k: x[prefix + k].astype(np.float64) for k in PARAMS}


def solve_forward(x, p):
    obs = to_input(x["obs_u8"]) if "obs_u8" in x else x["obs"].astype(np.float64)
    q, c = forward(_weights(x), obs, p["conv_stride"])
    return {"q": q, "conv": c["conv"], "pool": c["pool"], "hidden": c["hidden"]}


def solve_grads(x, p):
    loss, g = grads(_weights(x), x["obs"].astype(np.float64), x["actions"], x["y"],
                    p["conv_stride"])
    return {"loss": np.float64(loss), **{f"grad.{k}": v for k, v in g.items()}}


def solve_update(x, p):
    """D <- before then new; one Adam step per mini-batch of `order`, targets from the
    current weights."""
    D = {f: np.concatenate([x[f"before.{f}"], x[f"new.{f}"]]) for f in DATASET}
    w, s, losses = _weights(x, "theta0."), p["conv_stride"], []

    def batches():
        for start in range(0, len(x["order"]), p["batch_size"]):
            i = x["order"][start:start + p["batch_size"]]
            next_q, _ = forward(w, to_input(D["next_obs_u8"][i]), s)
            y = np.array([td_target(r, t, q, p["gamma"], p["terminal"]) for r, t, q in zip(
                D["rewards"][i], D["terminals"][i], next_q.tolist(), strict=True)])
            loss, g = grads(w, to_input(D["obs_u8"][i]), D["actions"][i], y, s)
            losses.append(loss)
            yield g

    adam_run(w, batches(), p)
    return {**{f"dataset.{f}": D[f] for f in DATASET}, "losses": np.array(losses),
            **{f"theta.{k}": w[k] for k in PARAMS}}


SOLVERS = {"eq2": solve_eq2, "eq3": solve_eq3, "td_targets": solve_td,
           "adam": solve_adam, "sim_step": solve_step, "sim_observe": solve_observe,
           "qnet_forward": solve_forward, "qnet_grads": solve_grads, "q_update": solve_update}


def covered(entry, select):
    """Whether this adapter solves the case (and --select, if given, names it)."""
    def hit(globs):
        return any(fnmatch.fnmatchcase(entry["name"], p) or fnmatch.fnmatchcase(entry["stage"], p)
                   for p in globs.split(","))
    return entry["kind"] in SOLVERS and hit(CASES) and (select is None or hit(select))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vectors", nargs="?")
    ap.add_argument("--out")
    ap.add_argument("--select", help="comma-separated globs: solve only these cases")
    ap.add_argument("--cases", action="store_true", help="print the cases covered, for --select")
    args = ap.parse_args(argv)
    if args.cases:
        print(CASES)
        return 0
    if not args.vectors or not args.out:
        ap.error("give VECTORS and --out RESULTS")
    src, dst = pathlib.Path(args.vectors), pathlib.Path(args.out)
    manifest = json.loads((src / "manifest.json").read_text())
    entries = []
    for entry in manifest["cases"]:
        if not covered(entry, args.select):
            continue
        x = {f: np.load(src / ref["file"]) for f, ref in entry["inputs"].items()}
        outputs = {}
        for field, arr in SOLVERS[entry["kind"]](x, entry["params"]).items():
            rel = f"{entry['name']}/outputs/{field}.npy"
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            np.save(dst / rel, arr)
            outputs[field] = {"file": rel}
        entries.append({"name": entry["name"], "outputs": outputs})
    (dst / "manifest.json").write_text(json.dumps({
        "schema": "refdop-oracle", "schema_version": SCHEMA_VERSION,
        "kind": "results", "implementation": "examples/oracle_adapter.py", "cases": entries},
        indent=1))
    print(f"wrote {len(entries)} cases to {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
