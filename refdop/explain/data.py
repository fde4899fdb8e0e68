"""Every number the explainer shows, in one JSON-able dict built from a Recording.

The page and its Markdown twin render this dict and nothing else, and the page embeds it
(<script type="application/json" id="refdop-data">), so that a test can parse back every
number shown. Non-finite floats are the strings "inf", "-inf" and "nan" (JSON has none).
The few numbers computed here, not by the search, are arithmetic on the search's own
outputs, each named where it is made: Eq. 2's threshold, Eq. 3's bonus (score - value),
the mean return of an edge (refdop.search.tree.mean_values), the roll-outs' returns are
the trace's G.
"""

from __future__ import annotations

import math

import numpy as np

import refdop
from refdop import config as cfg
from refdop.search import admissible_mask
from refdop.search import tree as T

from .replay import Frame, step_rollouts, steps_of

SCHEMA = "refdop-explain/1"


def jsonable(x):
    """numpy and Python values -> JSON values; non-finite floats as strings."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return "nan"
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")
    return x


def unjson(x):
    """The inverse of jsonable for numbers: "inf", "-inf", "nan" back to floats."""
    if isinstance(x, list):
        return [unjson(v) for v in x]
    if isinstance(x, dict):
        return {k: unjson(v) for k, v in x.items()}
    return float(x) if x in ("inf", "-inf", "nan") else x


def eq2_view(q: np.ndarray, mask: np.ndarray, lam: float, eps_A: float, mode: str,
             u: np.ndarray) -> dict:
    """Eq. 2 at one node: the thresholded set by refdop.search.admissible.admissible_mask
    (u_extra = 1: no extra action), the search's own set `mask`, and the extra action the
    probability reading drew with u_extra = u[0], u_pick = u[1] (kernel row layout)."""
    top = float(np.max(q))
    threshold = lam * top + (eps_A if mode == "offset" else 0.0)  # Eq. 2's right-hand side
    base = admissible_mask(q, lam, eps_A, mode, 1.0, 0.0)
    extra = np.flatnonzero(mask & ~base)
    outside = np.flatnonzero(~base)
    e = int(extra[0]) if extra.size else None
    return dict(lam=lam, eps_A=eps_A, mode=mode, max_q=top, threshold=threshold,
                thresholded=base, mask=mask, size=int(mask.sum()), extra=e,
                u_extra=float(u[0]), u_pick=float(u[1]), outside=int(outside.size),
                extra_position=None if e is None else int(np.searchsorted(outside, e)))


def _bonus(scores: np.ndarray, value: np.ndarray, mask: np.ndarray) -> list:
    """Eq. 3's exploration term e = score - value for each candidate (+inf unvisited),
    None for actions outside the candidate set."""
    return [None if not m else (math.inf if math.isinf(s) else s - v)
            for s, v, m in zip(scores.tolist(), value.tolist(), mask.tolist(), strict=True)]


def _node_rows(tree, n: int) -> dict:
    eta, vsum = tree.eta[n], tree.edge_value_sum[n]
    return dict(eta=eta, edge_mean=T.mean_values(eta, vsum), edge_sum=vsum,
                candidate=tree.candidate[n], q=tree.q[n], expanded=tree.child[n] >= 0)


def tree_view(tree, sim, s_t, trace, upto: list[tuple[int, int]]) -> dict:
    """The part of `tree` the call searched by the steps `upto`: slots (the drawing's
    nodes: root, then one per (action, node) path prefix) and, per tree node, its
    statistics; rows for the nodes searched in these steps (and the root)."""
    root = tree.find(int(sim.keys(np.asarray(s_t)[None])[0]))
    slots = [dict(id=0, parent=None, action=None, node=root, depth=0)]
    index = {(): 0}
    searched = {root}
    by_descent: dict[int, list[int]] = {}
    for d, h in upto:
        by_descent.setdefault(d, []).append(h)
    for d, hs in by_descent.items():
        prefix: tuple = ()
        for h in hs:
            n, a = int(trace.node[d, h - 1]), int(trace.action[d, h - 1])
            searched.add(n)
            nxt = tree.find(int(sim.keys(trace.s2[d, h - 1][None])[0]))  # the node of s'
            prefix = (*prefix, (a, nxt))
            if prefix not in index:
                index[prefix] = len(slots)
                slots.append(dict(id=len(slots), parent=index[prefix[:-1]], action=a,
                                  node=nxt, depth=h))
    nodes = {}
    for s in slots:
        n = s["node"]
        if n < 0 or n in nodes:
            continue
        v = int(tree.node_visits[n])
        nodes[n] = dict(visits=v, value_sum=float(tree.node_value_sum[n]),
                        mean=float(tree.node_value_sum[n]) / v if v else math.nan,
                        terminal=bool(tree.node_terminal[n]), key=int(tree.node_key[n]))
        if n in searched:
            nodes[n].update(_node_rows(tree, n))
    return dict(slots=slots, nodes=nodes)


def _step_view(rec, frames: list[Frame], k: int, prev_tree) -> dict:
    c, call = rec.config, rec.call
    tr, U = call.result.trace, call.result.uniforms
    f = frames[k]
    d, h, i = f.d, f.h, f.h - 1
    value, mask, scores = tr.value[d, i], tr.mask[d, i], tr.scores[d, i]
    state = call.s_t if h == 1 else tr.s2[d, i - 1]
    step = dict(d=d, h=h, node=int(tr.node[d, i]), state=state, value=value,
                eta=tr.eta[d, i], mask=mask, expanded=tr.expanded[d, i], scores=scores,
                bonus=_bonus(scores, value, mask), action=int(tr.action[d, i]),
                u_tie=float(U[d, i, 2]), s2=tr.s2[d, i], r=float(tr.r[d, i]),
                terminal=bool(tr.t[d, i]), G=tr.G[d, i])
    if call.rule == "admissible":
        step["eq2"] = eq2_view(value, mask, call.lam, c.eps_A, c.eps_mode, U[d, i])
    ros = step_rollouts(frames, k, c.M, c.rollout_cap)
    step["rollouts"] = [dict(actions=ro["actions"], rewards=ro["rewards"],
                             terminal=ro["terminal"], steps=len(ro["actions"]), G=tr.G[d, i, m])
                        for m, ro in enumerate(ros)]
    backup = []
    for j in range(h):
        n, a = int(tr.node[d, j]), int(tr.action[d, j])
        backup.append(dict(k=j, node=n, action=a, reward=float(tr.r[d, j]),
                           returns=tr.backed[d, i, j], eta_before=int(prev_tree.eta[n, a]),
                           eta_after=int(f.tree.eta[n, a]),
                           sum_after=float(f.tree.edge_value_sum[n, a])))
    step["backup"] = backup
    return step


def _update_view(u) -> dict | None:
    if u is None:
        return None
    out = dict(n_data=u.n_data, batch_size=u.batch_size, passes=u.passes, steps=len(u.losses),
               steps_per_pass=-(-u.n_data // u.batch_size), losses=u.losses, loss=u.loss,
               q_before=u.q_before, q_after=u.q_after)
    if u.batch is not None:
        out["batch"] = dict(u.batch)
    return out


def build(rec, frames: list[Frame], q_star) -> dict:
    """The data dict of a Recording, its replayed frames and Q* (None or a QStar)."""
    c, call, sim = rec.config, rec.call, rec.sim
    tr = call.result.trace
    steps = steps_of(tr)
    meta = dict(task=rec.task, seed=rec.seed, iteration=call.iteration, step=call.step,
                lam=call.lam, rule=call.rule, rollout=call.rollout, D=c.descents, H=c.H,
                M=c.M, C=c.C, gamma=c.gamma, eps_A=c.eps_A, eps_mode=c.eps_mode,
                T=c.T, version=refdop.__version__, config=cfg.to_dict(c),
                command=f"python -m refdop.explain {rec.task} --seed {rec.seed} "
                        f"--iteration {call.iteration} --step {call.step}"
                        + "".join(f" --set {o}" for o in rec.overrides))
    before = None
    if call.before is not None:
        before = dict(s=call.before[0], a=call.before[1], after_reset=call.before[2])
    q = dict(theta=call.q_row, argmax=None if call.q_row is None else int(np.argmax(call.q_row)),
             star=None, star_argmax=None, star_residual=None)
    if q_star is not None:
        row = q_star.rows(call.s_t[None])[0]
        q.update(star=row, star_argmax=int(np.argmax(row)), star_residual=q_star.residual)
    data = dict(schema=SCHEMA, meta=meta, actions=list(sim.action_names),
                state=dict(s_t=call.s_t, key=int(sim.keys(call.s_t[None])[0]),
                           terminal=bool(sim.is_terminal(call.s_t)), before=before,
                           obs_shape=list(sim.obs_shape)),
                q=q, eq2=None, steps=[], frames=[])
    if steps and call.rule == "admissible":
        data["eq2"] = eq2_view(tr.value[0, 0], tr.mask[0, 0], call.lam, c.eps_A, c.eps_mode,
                               call.result.uniforms[0, 0])
    data["frames"].append(dict(label="before the call", d=None, h=None,
                               tree=tree_view(call.tree_before, sim, call.s_t, tr, [])))
    prev = call.tree_before
    for k, f in enumerate(frames):
        data["steps"].append(_step_view(rec, frames, k, prev))
        data["frames"].append(dict(label=f"descent {f.d + 1} of {c.descents}, depth {f.h} of "
                                         f"{c.H}", d=f.d, h=f.h,
                                   tree=tree_view(f.tree, sim, call.s_t, tr, steps[:k + 1])))
        prev = f.tree
    ex = call.result.executed
    data["executed"] = dict(states=ex.states, actions=ex.actions, rewards=ex.rewards,
                            next_states=ex.next_states, terminals=ex.terminals,
                            data_before=call.data_before, data_after=call.data_after)
    data["update"] = _update_view(rec.update)
    return jsonable(data)
