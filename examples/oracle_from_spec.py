"""An outside implementation of every oracle case, written from the specification alone.

Written from the documents only: docs/oracle.md (the format), docs/spec/*.md (every
computation), README.md, PAPER_NOTES.md, the paper and the vectors themselves, by an
engineer who never read refdop's source (nor the example adapters); the only refdop code
it ever ran is `refdop-oracle check`. It imports neither refdop nor sims: NumPy, and
Pillow for the images. Where the documents left a choice open, the gap was closed in the
documents and this code followed the new text. Run it as

    refdop-oracle export VECTORS      # or use refdop's committed tests/oracle
    python examples/oracle_from_spec.py VECTORS --out RESULTS [--select GLOBS]
    refdop-oracle check VECTORS --results RESULTS

This file holds the I/O loop, nav's simulator and images, Eq. 2, Eq. 3 and the TD
targets; the other stages live next to it:

    oracle_from_spec_sims.py    fetch and handover: steps, keys, the pose table (IK)
    oracle_from_spec_views.py   the fetch and handover images (Pillow)
    oracle_from_spec_nn.py      the Q-network, its gradients, Adam, one UPDATE pass
    oracle_from_spec_search.py  the search (UCT_DOP) on nav and fetch
"""
import argparse
import fnmatch
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
CASES = "*"  # every case of the suite (for --select)

# ---------------------------------------------------------------- nav (docs/spec/nav.md)

NAV_MOVES = ((0, 0), (-1, 0), (1, 0), (0, 1), (0, -1))  # noop, up, down, right, left
NAV_A = 125


def nav_key(s):
    s = [int(v) for v in s]
    return s[0] + 16 * s[1] + 256 * s[2] + 4096 * (s[3] + 16 * s[4] + 256 * s[5])


def nav_distance(s):
    return sum(abs(s[j] // 4 - s[3 + j] // 4) + abs(s[j] % 4 - s[3 + j] % 4) for j in range(3))


def nav_terminal(s):
    return nav_distance(s) == 0


def nav_step(s, a, u0, u1, noise):
    """One nav step: returns (s' as a tuple of 6 ints, reward, terminal)."""
    s = tuple(int(v) for v in s)
    a = int(a)
    if u0 < noise:
        a = min(int(math.floor(u1 * 125)), 124)
    p = s[:3]
    d = []
    for j in range(3):
        m = (a // 5 ** j) % 5
        row, col = p[j] // 4 + NAV_MOVES[m][0], p[j] % 4 + NAV_MOVES[m][1]
        d.append(4 * row + col if 0 <= row < 4 and 0 <= col < 4 else p[j])
    while True:
        conflict = [j for j in range(3) if d[j] != p[j] and any(
            k != j and (d[j] == d[k] or (d[j] == p[k] and d[k] == p[j])) for k in range(3))]
        if not conflict:
            break
        for j in conflict:
            d[j] = p[j]
    s2 = tuple(d) + s[3:]
    dist = nav_distance(s2)
    return s2, 1.0 - dist / 18.0, dist == 0


NAV_DISC_8 = ["........", "...###..", "..#####.", ".#######",
              ".#######", ".#######", "..#####.", "...###.."]
NAV_DISC_4 = ["....", "..#.", ".###", "..#."]


def nav_disc(c):
    """The disc bitmap of a c x c block: nav.md's bitmaps for c = 4 and 8; other sizes with
    Pillow's ellipse in nav.md's box (k, k, c - 1, c - 1), k = max(1, c // 8)."""
    if c in (4, 8):
        return np.array([[ch == "#" for ch in row] for row in {8: NAV_DISC_8, 4: NAV_DISC_4}[c]])
    from PIL import Image, ImageDraw
    k = max(1, c // 8)
    im = Image.new("L", (c, c), 0)
    ImageDraw.Draw(im).ellipse([k, k, c - 1, c - 1], fill=255)
    return np.asarray(im) > 0


def nav_image(s, size):
    c = size // 4
    disc = nav_disc(c)
    img = np.zeros((3, size, size), np.uint8)
    for j in range(3):
        g, p = int(s[3 + j]), int(s[j])
        r0, c0 = c * (g // 4), c * (g % 4)
        block = img[j, r0:r0 + c, c0:c0 + c]
        block[0, :] = block[-1, :] = block[:, 0] = block[:, -1] = 255
        r0, c0 = c * (p // 4), c * (p % 4)
        img[j, r0:r0 + c, c0:c0 + c][disc] = 255
    return img


def solve_sim_nav(case, x):
    return step_outputs(x, lambda s, a, u: nav_step(s, a, u[0], u[1], case["params"]["noise"]),
                        nav_key)


def step_outputs(x, step, key):
    nxt, rew, term, keys = [], [], [], []
    for s, a, u in zip(x["states"], x["actions"], x["u"], strict=True):
        s2, r, t = step(s, a, u)
        nxt.append(s2)
        rew.append(r)
        term.append(t)
        keys.append(key(s2))
    return {"next_states": np.array(nxt, np.int64), "rewards": np.array(rew, np.float64),
            "terminals": np.array(term, bool), "keys": np.array(keys, np.int64)}


# ------------------------------------------------------- Eq. 2, Eq. 3 (spec/selection.md)

def eq2_mask(q, lam, eps_A, u_extra, u_pick, mode):
    q = np.asarray(q, np.float64)
    top = q.max()
    if mode == "offset":
        return (q >= lam * top + eps_A) | (q == top)
    mask = (q >= lam * top) | (q == top)
    outside = np.flatnonzero(~mask)
    if u_extra < eps_A and len(outside) > 0:
        mask[outside[min(int(math.floor(u_pick * len(outside))), len(outside) - 1)]] = True
    return mask


def eq3_scores(values, eta, candidate, C, value_kind):
    """Eq. 3's scores and the value term of each action (for the tie-break)."""
    n = int(np.sum(eta))
    L = math.log(n) if n > 0 else 0.0
    A = len(values)
    scores = np.empty(A)
    term = np.zeros(A)
    for a in range(A):
        if value_kind == "q":
            term[a] = values[a]
        elif eta[a] > 0:
            term[a] = values[a] / eta[a]
        if not candidate[a]:
            scores[a] = -math.inf
        elif eta[a] == 0:
            scores[a] = math.inf
        else:
            scores[a] = term[a] + C * math.sqrt(L / eta[a])
    return scores, term


def eq3_select(scores, term, u):
    tied = np.flatnonzero(scores == scores.max())
    best_term = term[tied].max()
    tied = tied[term[tied] == best_term]
    return int(tied[min(int(math.floor(u * len(tied))), len(tied) - 1)])


def solve_eq2(case, x):
    mode = case["params"]["mode"]
    return {"mask": np.array([eq2_mask(x["q"][k], x["lam"][k], x["eps_A"][k], x["u_extra"][k],
                                       x["u_pick"][k], mode) for k in range(len(x["q"]))])}


def solve_eq3(case, x):
    scores, actions = [], []
    for k in range(len(x["values"])):
        sc, term = eq3_scores(x["values"][k], x["eta"][k], x["candidate"][k], x["C"][k],
                              case["params"]["value"])
        scores.append(sc)
        actions.append(eq3_select(sc, term, x["u"][k]))
    return {"scores": np.array(scores), "action": np.array(actions, np.int64)}


# ------------------------------------------------------- TD targets (spec/network.md)

def td_targets(rewards, terminals, next_q, gamma, terminal_rule):
    y = np.empty(len(rewards))
    for b in range(len(rewards)):
        if not terminals[b]:
            y[b] = rewards[b] + gamma * np.max(next_q[b])
        elif terminal_rule == "absorbing":
            y[b] = rewards[b] / (1.0 - gamma)
        else:
            y[b] = rewards[b]
    return y


def solve_td(case, x):
    p = case["params"]
    return {"y": td_targets(x["rewards"], x["terminals"], x["next_q"], p["gamma"], p["terminal"])}


# ------------------------------------------------------------------ dispatch and I/O

def solve_sim_step(case, x):
    task = case["params"]["task"]
    if task == "nav":
        return solve_sim_nav(case, x)
    import oracle_from_spec_sims as sims
    return sims.solve_sim_step(case, x)


def solve_sim_observe(case, x):
    task, size = case["params"]["task"], case["params"]["obs_size"]
    if task == "nav":
        return {"obs_u8": np.array([nav_image(s, size) for s in x["states"]]),
                "keys": np.array([nav_key(s) for s in x["states"]], np.int64)}
    import oracle_from_spec_sims as sims
    return sims.solve_sim_observe(case, x)


def solve_fetch_valid(case, x):
    import oracle_from_spec_sims as sims
    return sims.solve_fetch_valid(case, x)


def solve_nn(case, x):
    import oracle_from_spec_nn as nn
    return nn.solve(case, x)


def solve_search(case, x):
    import oracle_from_spec_search as search
    return search.solve_search(case, x)


SOLVERS = {"sim_step": solve_sim_step, "sim_observe": solve_sim_observe,
           "fetch_valid": solve_fetch_valid, "eq2": solve_eq2, "eq3": solve_eq3,
           "td_targets": solve_td, "qnet_forward": solve_nn,
           "qnet_grads": solve_nn, "adam": solve_nn, "q_update": solve_nn,
           "search": solve_search}


def selected(case, globs):
    return not globs or any(fnmatch.fnmatch(case["name"], g) or fnmatch.fnmatch(case["stage"], g)
                            for g in globs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vectors")
    ap.add_argument("--out", required=True)
    ap.add_argument("--select", default="")
    args = ap.parse_args(argv)
    globs = [g for g in args.select.split(",") if g]
    with open(os.path.join(args.vectors, "manifest.json")) as f:
        manifest = json.load(f)
    results = []
    for case in manifest["cases"]:
        if not selected(case, globs):
            continue
        x = {name: np.load(os.path.join(args.vectors, spec["file"]), allow_pickle=False)
             for name, spec in case["inputs"].items()}
        try:
            out = SOLVERS[case["kind"]](case, x)
        except NotImplementedError as e:
            print(f"skip {case['name']}: {e}", file=sys.stderr)
            continue
        entry = {"name": case["name"], "outputs": {}}
        for field, arr in out.items():
            want = case["outputs"][field]
            rel = f"{case['name']}/outputs/{field}.npy"
            path = os.path.join(args.out, rel)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            np.save(path, np.asarray(arr, dtype=want["dtype"], order="C"),
                    allow_pickle=False)
            entry["outputs"][field] = {"file": rel}
        results.append(entry)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "manifest.json"), "w") as f:
        json.dump({"schema": "refdop-oracle", "schema_version": 2, "kind": "results",
                   "implementation": "examples/oracle_from_spec.py (written from docs/ alone)",
                   "cases": results}, f, indent=1)
    print(f"wrote {len(results)} cases to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
