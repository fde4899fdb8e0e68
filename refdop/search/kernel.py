"""The one search of refdop: UCT_DOP(s_t, lambda_i, eps_A) in Numba (Sec. 3.2, Alg. 1 line 2).

Every search runs this code: the training searches of DOP, Q-CP and the UCT baselines,
the planner evaluation, the oracle's search cases and the explainer. Python drives it
(refdop.search.search) and never re-implements it; under NUMBA_DISABLE_JIT=1 the very
same functions run as plain Python.

One descent from the root s_t, for h = 1 .. H (the paper's s_{t+(h-1)} is `s`):

    (a) candidates : the rule's candidate set at s (RULE_ADMISSIBLE: Eq. 2 on Q(s, .),
                     refdop.search.admissible; RULE_ALL: every action; RULE_ONE_RANDOM:
                     one uniformly random action); each candidate not expanded before
                     is expanded: one simulator step, whose child state becomes a node
    (b) select     : a* = argmax_{a in candidates} value(a) + C sqrt(log sum eta / eta(a))
                     (Eq. 3; value = Q(s, a) for the admissible rule, the mean backed-up
                     return for the others; refdop.search.tree.select_action)
        execute    : s' ~ step(s, a*), a fresh simulator sample: the transition
                     (s, a*, r, s') is recorded (D^i collects it)
    (c) roll out   : M roll-outs from s' with epsilon-greedy pi^{i-1}, until a terminal
                     state or `cap` steps; at a terminal s' itself, M returns V(s')
        back up    : the M discounted returns along the path (tree.backup)

A descent ends early at a terminal s'. D descents run per call.

Randomness is an input: U[k, d, h] is one row of uniforms per (decision k, descent d,
depth h), laid out by role, so that no draw depends on the tree (`row_width`):

    0, 1            the rule (admissible: the extra action's u_extra, u_pick;
                    one-random: the action)
    2               Eq. 3's tie-break u
    3, 4            the executed step's noise pair (u0, u1)
    5 + 2a, 6 + 2a  the noise pair of the expansion step of action a
    5 + 2A + 5 (m cap + j) + (0 epsilon, 1 its random action, 2 the action where the
                    tree policy knows the state not, 3, 4 the step's noise pair)
                    roll-out m, step j

Q comes from tables of rows keyed by state (`QTable`): `q` for Eq. 2 and 3, `qr` for
the roll-outs' greedy action (the same table when Q_theta and pi^{i-1} agree). The
kernel cannot run the network, so a row a search needs may be missing. Each depth
step therefore first *plans* (reads only: Q(s), the candidates, the choice, the
executed step, the roll-outs) and then *commits* (expansions, the new nodes, the
records, the backup). A missing row is recorded and planning goes on with a zero
row, to find the rows the search needs next; then

    speculate = False   the step stops before committing anything (status STOPPED);
                        the caller adds the rows and calls again, and the search
                        resumes at the same step (its cursor), so it never reads a
                        made-up Q. For a tree that persists (training).
    speculate = True    the step commits and the decision goes on; it ends MISSED and
                        the caller runs it again, from scratch on a fresh tree, once
                        the rows are there. For fresh trees (the planner), where
                        finding every missing row in one pass is cheaper. From its
                        first miss on, a decision only looks for rows: its steps skip
                        the expansions, which read no row and whose work the run
                        again redoes.

A step that could create more nodes than the tree holds stops the same way (FULL).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from refdop.search.admissible import admissible_into
from refdop.search.tree import (
    _argmax_ties,
    backup,
    copy_into,
    find_or_add,
    greedy_edge,
    root_action,
    tt_find,
    ucb_scores,
)
from refdop.values import terminal_value
from sims import cache_guard
from sims.base import sim_key, sim_step, sim_terminal

# The cached kernels below inline the simulators' kernels and the search's own helpers:
# drop their cache whenever one of those files changes.
cache_guard.drop_stale(__file__, ("sims/*.py", "refdop/search/*.py", "refdop/values.py"))

RULE_ADMISSIBLE, RULE_ALL, RULE_ONE_RANDOM = 0, 1, 2
ROLLOUT_RANDOM, ROLLOUT_Q, ROLLOUT_TREE = 0, 1, 2
#: root modes: tree.root_action's 0 ('mean') and 1 ('visits'), and root_action_by_reward
ROOT_MEAN, ROOT_VISITS, ROOT_REWARD = 0, 1, 2
#: status of a decision
DONE, STOPPED, MISSED, FULL = 0, 1, 2, 3
#: counters[i]
SIM_CALLS, EXPANSIONS, CANDIDATES, SEARCHED, N_MISS, N_EXEC, N_ROLLOUT = range(7)


def row_width(n_actions: int, M: int, cap: int) -> int:
    """Uniforms per (decision, descent, depth) row."""
    return 5 + 2 * n_actions + 5 * M * cap


class Params(NamedTuple):
    """What one search call reads (refdop.search.search.SearchParams documents the
    meta-parameters; the rest is how the caller runs it)."""

    rule: int
    lam: float
    eps_A: float
    offset: bool          # eps_A is Eq. 2's offset (else a probability)
    C: float
    gamma: float
    M: int
    cap: int              # rollout_cap
    H: int
    D: int                # descents
    absorbing: bool       # the terminal value r / (1 - gamma) (else 0)
    rollout: int          # ROLLOUT_RANDOM, ROLLOUT_Q or ROLLOUT_TREE
    rollout_eps: float
    root_mode: int        # tree.root_action's mode
    speculate: bool       # module docstring
    fresh: bool           # clear the tree before every decision
    record: bool          # record executed transitions, roll-outs, generated keys, trace


class QTable(NamedTuple):
    """Q rows by state key: an open-addressing table keys -> rows (refdop.search.tree's
    hash), values float64 [R, A] and their argmax best int64 [R] (lowest index on ties)."""

    keys: np.ndarray
    rows: np.ndarray
    values: np.ndarray
    best: np.ndarray


class Buffers(NamedTuple):
    """The kernel's outputs and its resumable cursor, for K decisions.

    Per decision: action, status, explored (nodes of a fresh tree, or the tree's count),
    calls int64 [K]; the cursor d, h int64 [K], s int64 [K, S], path_nodes int32
    [K, H+1], path_actions int64 [K, H], path_rewards float64 [K, H]. For a recording
    caller (one decision): executed transitions ex_* [D H, ...]; roll-out transitions
    ro_* [D H M cap, ...]; gen_keys int64 [D H M cap], the roll-outs' next states'
    keys; counters int64 [7] (module constants); misses: miss_states int64 [B, S] and
    miss_table int8 [B] (0: q, 1: qr)."""

    action: np.ndarray
    status: np.ndarray
    explored: np.ndarray
    calls: np.ndarray
    cur_d: np.ndarray
    cur_h: np.ndarray
    cur_s: np.ndarray
    path_nodes: np.ndarray
    path_actions: np.ndarray
    path_rewards: np.ndarray
    ex_s: np.ndarray
    ex_a: np.ndarray
    ex_r: np.ndarray
    ex_s2: np.ndarray
    ex_t: np.ndarray
    ro_s: np.ndarray
    ro_a: np.ndarray
    ro_r: np.ndarray
    ro_s2: np.ndarray
    ro_t: np.ndarray
    gen_keys: np.ndarray
    counters: np.ndarray
    miss_states: np.ndarray
    miss_table: np.ndarray


class Trace(NamedTuple):
    """What each committed depth step of one decision saw, [D, H, ...] (zero-size when
    not traced): node; value (Q or the mean return) [A]; eta [A] before the choice;
    mask [A] (the candidates); expanded [A] (candidates expanded now); scores [A]
    (Eq. 3); action a*; next state s2 [S], reward r, terminal t; returns G [M];
    backed [H, M]: the returns the backup added along the path's edges 0 .. h-1."""

    node: np.ndarray
    value: np.ndarray
    eta: np.ndarray
    mask: np.ndarray
    expanded: np.ndarray
    scores: np.ndarray
    action: np.ndarray
    s2: np.ndarray
    r: np.ndarray
    t: np.ndarray
    G: np.ndarray
    backed: np.ndarray


# The kernels below take arrays one by one, not the tuples above: a tuple handed to a
# function, or a tuple's field read, costs a reference-count pair per array, and
# `search` unpacks each tuple once.


@njit(cache=True)
def _miss(counters, miss_states, miss_table, state, table):
    """Record that the row of `state` in table 0 (q) or 1 (qr) is missing."""
    n = counters[N_MISS]
    if n < miss_states.shape[0]:
        copy_into(miss_states[n], state)
        miss_table[n] = table
    counters[N_MISS] = n + 1


@njit(cache=True)
def _candidates(rule, value, lam, eps_A, offset, u0, u1, mask):
    """Step (a)'s candidate set into mask bool [A]: Eq. 2 on value = Q(s, .), every
    action, or the one action floor(u0 A). Returns its size."""
    if rule == RULE_ADMISSIBLE:
        return admissible_into(value, lam, eps_A, offset, u0, u1, mask)
    if rule == RULE_ALL:
        mask[:] = True
        return mask.shape[0]
    mask[:] = False
    mask[min(int(u0 * mask.shape[0]), mask.shape[0] - 1)] = True
    return 1


@njit(cache=True)
def _rollouts(p, sim, s, U_row, qk, qrows, qbest, ttk, ttn, eta, vsum, counters,
              miss_states, miss_table, rec, n_ro, G, state, nxt):
    """Step (c): M epsilon-greedy roll-outs from s, their discounted returns into G [M]:

        G_m = sum_j gamma^j r_j  (+ gamma^(j+1) V(s_j+1) when s_j+1 is terminal)

    The roll-out policy is epsilon-greedy on pi^{i-1}: greedy in the Q rows (qk, qrows,
    qbest: a QTable's; action 0 while a row is missing), or in the tree (ttk, ttn, eta,
    vsum), or uniform (p.rollout). With p.record, every transition goes to the record
    rec (gen_keys, ro_s, ro_a, ro_r, ro_s2, ro_t) from row n_ro on; only the caller's
    commit claims the rows. Returns the simulator calls."""
    gen_keys, ro_s, ro_a, ro_r, ro_s2, ro_t = rec
    A = eta.shape[1]
    off = 5 + 2 * A
    calls = 0
    for m in range(p.M):
        copy_into(state, s)
        g, disc = 0.0, 1.0
        for j in range(p.cap):
            b = off + 5 * (m * p.cap + j)
            a = -1
            if U_row[b] < p.rollout_eps:
                a = min(int(U_row[b + 1] * A), A - 1)
            elif p.rollout == ROLLOUT_Q:
                row = tt_find(qk, qrows, sim_key(sim, state))
                if row >= 0:
                    a = qbest[row]
                else:
                    _miss(counters, miss_states, miss_table, state, 1)
                    a = 0
            elif p.rollout == ROLLOUT_TREE:
                node = tt_find(ttk, ttn, sim_key(sim, state))
                if node >= 0:
                    a = greedy_edge(eta[node], vsum[node])
            if a < 0:  # random, or the tree knows the state not
                a = min(int(U_row[b + 2] * A), A - 1)
            r, t = sim_step(sim, state, a, U_row[b + 3], U_row[b + 4], nxt)
            calls += 1
            if p.record:
                gen_keys[n_ro] = sim_key(sim, nxt)
                copy_into(ro_s[n_ro], state)
                copy_into(ro_s2[n_ro], nxt)
                ro_a[n_ro], ro_r[n_ro], ro_t[n_ro] = a, r, t
                n_ro += 1
            g += disc * r
            disc *= p.gamma
            if t:
                g += disc * terminal_value(r, p.gamma, p.absorbing)
                break
            copy_into(state, nxt)
        G[m] = g
    return calls


@njit(cache=True)
def _trace_step(tr, d, h, n, value, eta_before, mask, expanded, scores, a, s2, r, t, G,
                path_rewards, gamma):
    """Record a committed step (Trace); `backed` replays the backup's arithmetic."""
    i = h - 1
    tr.node[d, i], tr.action[d, i], tr.r[d, i], tr.t[d, i] = n, a, r, t
    copy_into(tr.value[d, i], value)  # loops: a slice assignment would compile
    copy_into(tr.eta[d, i], eta_before)  # NumPy's broadcast and its error messages
    copy_into(tr.mask[d, i], mask)
    copy_into(tr.expanded[d, i], expanded)
    copy_into(tr.scores[d, i], scores)
    copy_into(tr.s2[d, i], s2)
    copy_into(tr.G[d, i], G)
    g = G.copy()
    for k in range(h - 1, -1, -1):
        for j in range(g.shape[0]):
            g[j] = path_rewards[k] + gamma * g[j]
            tr.backed[d, i, k, j] = g[j]


@njit(cache=True)
def search(p, sim, roots, todo, U, q, qr, tree, policy_tree, buf, trace):
    """Search from roots[k] (int64 [K, S]) for every k in `todo`, with uniforms U
    float64 [K, D, H, row_width]; writes buf (Buffers) and trace. A decision whose
    cursor (buf.cur_d, cur_h, cur_s) is past its start resumes there. On a fresh tree
    (p.fresh) each decision's root action and explored count are its own."""
    (node_key, node_visits, node_value_sum, node_terminations, node_depth, node_terminal,
     node_state, child, eta, vsum, edge_reward, tree_q, candidate, tt_keys, tt_nodes,
     n_nodes) = tree
    ex_s, ex_a, ex_r, ex_s2, ex_t = buf.ex_s, buf.ex_a, buf.ex_r, buf.ex_s2, buf.ex_t
    rec = (buf.gen_keys, buf.ro_s, buf.ro_a, buf.ro_r, buf.ro_s2, buf.ro_t)
    counters, miss_states, miss_table = buf.counters, buf.miss_states, buf.miss_table
    qk, qrows, qvalues = q.keys, q.rows, q.values
    rk, rrows, rbest = qr.keys, qr.rows, qr.best
    pk, pn, peta, pvsum = (policy_tree.tt_keys, policy_tree.tt_nodes, policy_tree.eta,
                           policy_tree.edge_value_sum)
    tracing = trace.node.shape[0] > 0
    A, S = child.shape[1], roots.shape[1]
    zero, mask, expanded = np.zeros(A), np.zeros(A, np.bool_), np.zeros(A, np.bool_)
    eta_before, G = np.zeros(A, np.int64), np.empty(p.M)
    s2, nxt, state = np.empty(S, np.int64), np.empty(S, np.int64), np.empty(S, np.int64)
    for k in todo:
        if p.fresh:
            tt_keys[:] = -1
            n_nodes[0] = 0
            buf.calls[k] = 0
        buf.status[k] = DONE
        s, path_nodes = buf.cur_s[k], buf.path_nodes[k]
        path_actions, path_rewards = buf.path_actions[k], buf.path_rewards[k]
        root = find_or_add(node_key, node_visits, node_value_sum, node_terminations,
                           node_depth, node_terminal, node_state, child, eta, vsum, tt_keys,
                           tt_nodes, n_nodes, sim_key(sim, roots[k]), roots[k], 0,
                           sim_terminal(sim, roots[k]))
        if root < 0:
            buf.status[k] = FULL
            continue
        path_nodes[0] = root
        misses_before = counters[N_MISS]
        d, h = buf.cur_d[k], buf.cur_h[k]
        while d < p.D and not node_terminal[root] and buf.status[k] == DONE:
            if h == 1:
                copy_into(s, roots[k])
            while h <= p.H:
                n = path_nodes[h - 1]
                u = U[k, d, h - 1]
                step_misses = counters[N_MISS]
                # --- plan: read only ----------------------------------------------------
                value = zero
                if p.rule == RULE_ADMISSIBLE:
                    row = tt_find(qk, qrows, sim_key(sim, s))
                    if row >= 0:
                        value = qvalues[row]
                    else:
                        _miss(counters, miss_states, miss_table, s, 0)
                n_cand = _candidates(p.rule, value, p.lam, p.eps_A, p.offset, u[0], u[1],
                                     mask)                                          # (a)
                copy_into(eta_before, eta[n])
                if p.rule == RULE_ADMISSIBLE:                                       # (b)
                    scores = ucb_scores(value, eta[n], mask, p.C, False)
                    a = _argmax_ties(scores, value, eta[n], False, u[2])
                else:
                    scores = ucb_scores(vsum[n], eta[n], mask, p.C, True)
                    a = _argmax_ties(scores, vsum[n], eta[n], True, u[2])
                r, t = sim_step(sim, s, a, u[3], u[4], s2)
                rolled = 0
                if t:                                                               # (c)
                    G[:] = terminal_value(r, p.gamma, p.absorbing)
                else:
                    rolled = _rollouts(p, sim, s2, u, rk, rrows, rbest, pk, pn, peta, pvsum,
                                       counters, miss_states, miss_table, rec,
                                       counters[N_ROLLOUT], G, state, nxt)
                if counters[N_MISS] > step_misses and not p.speculate:
                    buf.status[k] = STOPPED
                    break
                new = 1
                for b in range(A):
                    new += mask[b] and child[n, b] == -1
                if n_nodes[0] + new > node_key.shape[0]:
                    buf.status[k] = FULL
                    break
                # --- commit -------------------------------------------------------------
                calls = 1 + rolled
                looking = p.speculate and counters[N_MISS] > misses_before
                for b in range(A):  # (a) the expansions: one step per new candidate
                    expanded[b] = mask[b] and child[n, b] == -1 and not looking
                    if expanded[b]:
                        rb, tb = sim_step(sim, s, b, u[5 + 2 * b], u[6 + 2 * b], nxt)
                        child[n, b] = find_or_add(
                            node_key, node_visits, node_value_sum, node_terminations,
                            node_depth, node_terminal, node_state, child, eta, vsum, tt_keys,
                            tt_nodes, n_nodes, sim_key(sim, nxt), nxt, h, tb)
                        edge_reward[n, b] = rb
                        calls += 1
                        counters[EXPANSIONS] += 1
                if p.rule == RULE_ADMISSIBLE:
                    copy_into(tree_q[n], value)
                copy_into(candidate[n], mask)
                counters[CANDIDATES] += n_cand
                counters[SEARCHED] += 1
                n2 = find_or_add(node_key, node_visits, node_value_sum, node_terminations,
                                 node_depth, node_terminal, node_state, child, eta, vsum,
                                 tt_keys, tt_nodes, n_nodes, sim_key(sim, s2), s2, h, t)
                child[n, a], edge_reward[n, a] = n2, r                          # (b) executed
                path_nodes[h], path_actions[h - 1], path_rewards[h - 1] = n2, a, r
                if p.record:
                    e = counters[N_EXEC]
                    copy_into(ex_s[e], s)
                    copy_into(ex_s2[e], s2)
                    ex_a[e], ex_r[e], ex_t[e] = a, r, t
                    counters[N_EXEC] = e + 1
                    counters[N_ROLLOUT] += rolled
                if tracing:
                    _trace_step(trace, d, h, n, value, eta_before, mask, expanded, scores, a,
                                s2, r, t, G, path_rewards, p.gamma)
                backup(path_nodes, path_actions, path_rewards, h, G, p.gamma, node_visits,
                       node_value_sum, node_terminations, eta, vsum)              # back up
                buf.calls[k] += calls
                counters[SIM_CALLS] += calls
                copy_into(s, s2)
                h += 1
                if t:  # a terminal state ends the descent
                    break
            if buf.status[k] != DONE:
                buf.cur_d[k], buf.cur_h[k] = d, h
                break
            d, h = d + 1, 1
            buf.cur_d[k], buf.cur_h[k] = d, h
        if buf.status[k] == DONE and counters[N_MISS] > misses_before:
            buf.status[k] = MISSED  # speculative: run it again once the rows are in
        buf.explored[k] = n_nodes[0]
        buf.action[k] = root_action(eta[root], vsum[root], child[root], edge_reward[root],
                                    p.root_mode)
