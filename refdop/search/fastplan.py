"""The planner's search in one jitted kernel: UCT_DOP / UCT from K decision states at once.

It runs the algorithm of refdop.search.uct (read that first: the same steps, the same
candidate rules, Eq. 2, Eq. 3 and backup kernels), for simulators with jitted dynamics
(refdop.search.sim_kernels), with three differences that make it fast and replayable:

- Its random draws are an input. Each (decision k, descent d, depth h) owns one row
  U[k, d, h, :] of uniforms, laid out by role, so that no draw depends on the tree:

      0, 1          candidate rule (admissible: extra, pick; one-random: the action)
      2             selection tie-break u of Eq. 3
      3, 4          the executed step's noise pair
      5 + 2a, 6 + 2a   the expansion step of action a
      5 + 2A + 5 (m cap + j) + (0 epsilon, 1 random action, 2 unseen-state action,
                                3, 4 the step's noise pair)   roll-out m, step j

- Q comes from a table of rows keyed by state (`QTable`). A state whose row is missing
  is recorded, the decision goes on with a zero row, and it is marked failed; the
  caller computes the missing rows and runs the failed decisions again with the same
  uniforms. The first missing state of a decision is one its true search needs, so
  every rerun gets further, and the final run reads only true rows.
- The tree is fresh for every decision (the planner never shares the training tree).

Status per decision: OK, MISSED (rows missing) or FULL (tree capacity reached).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import overload

from refdop.search import cache_guard
from refdop.search.tree import _argmax_ties, _tt_put, backup, tt_find, ucb_scores
from sims.fetch import _step_one
from sims.handover_jit import handover_key, handover_step
from sims.nav import _step_into, reward_of_distance

# This file's cached kernels inline kernels of other files, whose changes Numba's cache
# does not see: drop this file's cache whenever one of them changes.
cache_guard.drop_stale(
    __file__, ("sims/nav.py", "sims/fetch.py", "sims/handover_jit.py", "refdop/search/tree.py")
)

NAV_ARGS, FETCH_ARGS = 5, 13  # the lengths of their constants tuples

OK, MISSED, FULL = 0, 1, 2
RULE_ADMISSIBLE, RULE_ALL, RULE_ONE_RANDOM = 0, 1, 2
RULE_IDS = {"admissible": RULE_ADMISSIBLE, "all": RULE_ALL, "one-random": RULE_ONE_RANDOM}
GREEDY_Q, GREEDY_TABLE = 0, 1  # roll-out greedy action: argmax of a Q row, or a key table


def row_width(n_actions: int, M: int, cap: int) -> int:
    """Uniforms per (decision, descent, depth)."""
    return 5 + 2 * n_actions + 5 * M * cap


def sim_step(args, state, a, u0, u1, out):
    """One transition of `state` under action a with the noise uniforms (u0, u1) into
    `out`; returns (reward, terminal). `args` is the simulator's constants tuple
    (refdop.search.sim_kernels): its length tells nav (5), fetch (13) and handover
    apart at compile time, so each simulator gets its own compiled kernel and no call
    carries another simulator's arrays. (Jitted callers get the overload below; this
    body serves plain Python, under NUMBA_DISABLE_JIT=1.)"""
    return _sim_step_impl(args, state, a, u0, u1, out)(args, state, a, u0, u1, out)


def sim_key(args, state):
    """The state key of `state`, as Simulator.key (the same dispatch as sim_step)."""
    return _sim_key_impl(args, state)(args, state)


@overload(sim_step, jit_options={"cache": True})
def _sim_step_impl(args, state, a, u0, u1, out):
    if len(args) == NAV_ARGS:

        def nav(args, state, a, u0, u1, out):
            noise, n_actions, p, d, inverse = args
            dist = _step_into(state, a, u0, u1, noise, n_actions, p, d, out)
            return reward_of_distance(dist, inverse), dist == 0

        return nav
    if len(args) == FETCH_ARGS:

        def fetch(args, state, a, u0, u1, out):
            # args: noise, axis, delta, dims, valid, origin, step, angle_step, goal, centre,
            # scales, weights, reach_tol (refdop.search.sim_kernels), _step_one's order
            s2, r, t = _step_one(state, a, u0, u1, *args)
            out[:] = s2
            return r, t

        return fetch

    def handover(args, state, a, u0, u1, out):
        return handover_step(state, a, u0, u1, args, out)

    return handover


@overload(sim_key, jit_options={"cache": True})
def _sim_key_impl(args, state):
    if len(args) == NAV_ARGS:

        def nav(args, state):
            return (
                state[0]
                + 16 * state[1]
                + 256 * state[2]
                + 4096 * (state[3] + 16 * state[4] + 256 * state[5])
            )

        return nav
    if len(args) == FETCH_ARGS:

        def fetch(args, state):
            dims = args[3]
            k = state[0]
            for i in range(1, 5):
                k = k * dims[i] + state[i]
            return k

        return fetch

    def handover(args, state):
        return handover_key(state, args)

    return handover


@njit(cache=True)
def _q_row(state, key, qt_keys, qt_rows, q_rows, misses, n_miss, zero):
    """Q row of `state` from the table, or `zero` after recording the miss."""
    r = tt_find(qt_keys, qt_rows, key)
    if r >= 0:
        return q_rows[r], n_miss
    if n_miss < misses.shape[0]:
        misses[n_miss, :] = state
    return zero, n_miss + 1


@njit(cache=True)
def _admissible(q, lam, eps_A, offset, u_extra, u_pick, mask):
    """Eq. 2 in place, as refdop.search.admissible.admissible_set with its uniforms given."""
    top = q.max()
    n_out = 0
    for a in range(q.shape[0]):
        mask[a] = (q[a] >= lam * top + eps_A) if offset else (q[a] >= lam * top)
        mask[a] = mask[a] or q[a] == top
        n_out += not mask[a]
    if not offset and u_extra < eps_A and n_out > 0:
        pick = min(int(u_pick * n_out), n_out - 1)
        for a in range(q.shape[0]):
            if not mask[a]:
                if pick == 0:
                    mask[a] = True
                    break
                pick -= 1


@njit(cache=True)
def _node(key, terminal, n_nodes, tree):
    """Node of `key`, created (with zero statistics) when new; returns (node, n_nodes),
    node -1 when the tree is full. `tree` as in plan_decisions."""
    (node_key, node_terminal, node_visits, node_value_sum, node_terminations, child, eta,
     edge_value_sum, _, tt_keys, tt_nodes) = tree
    n = tt_find(tt_keys, tt_nodes, key)
    if n >= 0:
        return n, n_nodes
    if n_nodes == node_key.shape[0]:
        return -1, n_nodes
    node_key[n_nodes], node_terminal[n_nodes] = key, terminal
    node_visits[n_nodes], node_value_sum[n_nodes], node_terminations[n_nodes] = 0, 0.0, 0
    child[n_nodes, :], eta[n_nodes, :], edge_value_sum[n_nodes, :] = -1, 0, 0.0
    _tt_put(tt_keys, tt_nodes, key, n_nodes)
    return n_nodes, n_nodes + 1


@njit(cache=True)
def _rollouts(s, U, off, args, p, qt, G, scratch):
    """M epsilon-greedy roll-outs from s; their discounted returns into G. Returns
    (simulator calls, misses so far)."""
    (M, cap, gamma, absorbing, eps, greedy_mode, n_actions) = p
    qt_keys, qt_rows, q_rows, q_best, g_keys, g_actions, misses, n_miss, zero = qt
    state, nxt = scratch
    calls = 0
    for m in range(M):
        state[:] = s
        g, disc = 0.0, 1.0
        for j in range(cap):
            b = off + 5 * (m * cap + j)
            key = sim_key(args, state)
            if greedy_mode == 0:  # GREEDY_Q: argmax of the row, lowest index on ties
                r = tt_find(qt_keys, qt_rows, key)
                if r >= 0:
                    greedy = q_best[r]
                else:
                    _, n_miss = _q_row(state, key, qt_keys, qt_rows, q_rows, misses, n_miss, zero)
                    greedy = 0
            else:  # GREEDY_TABLE: the tree policy's action, or uniform where unseen
                r = tt_find(g_keys, g_actions, key)
                greedy = r if r >= 0 else min(int(U[b + 2] * n_actions), n_actions - 1)
            a = min(int(U[b + 1] * n_actions), n_actions - 1) if U[b] < eps else greedy
            r, t = sim_step(args, state, a, U[b + 3], U[b + 4], nxt)
            calls += 1
            g += disc * r
            disc *= gamma
            if t:
                g += disc * (r / (1.0 - gamma) if absorbing else 0.0)
                break
            state[:] = nxt
        G[m] = g
    return calls, n_miss


@njit(cache=True)
def plan_decisions(
    roots,
    root_terminal,
    todo,
    U,
    args,
    params,
    qt,
    tree,
    miss_limit,
    out_action,
    out_status,
    out_explored,
    out_calls,
    root_mode,
):
    """Search from roots[k] for every k in `todo`; write each decision's root action,
    status, explored states (tree nodes) and simulator calls. Returns the misses count.
    A decision stops at the end of the depth step in which it recorded its
    `miss_limit`-th missing Q row (it will be run again).

    params = (rule, lam, eps_A, offset, C, gamma, M, cap, H, D, absorbing, eps,
    greedy_mode, n_actions); qt = (qt_keys, qt_rows, q_rows, q_best, g_keys, g_actions, misses,
    n_miss, zero); tree = (node_key, node_terminal, node_visits, node_value_sum,
    node_terminations, child, eta, edge_value_sum, edge_reward, tt_keys, tt_nodes).
    """
    (rule, lam, eps_A, offset, C, gamma, M, cap, H, D, absorbing, eps, greedy_mode, n_actions) = (
        params
    )
    qt_keys, qt_rows, q_rows, q_best, g_keys, g_actions, misses, n_miss, zero = qt
    (
        node_key,
        node_terminal,
        node_visits,
        node_value_sum,
        node_terminations,
        child,
        eta,
        edge_value_sum,
        edge_reward,
        tt_keys,
        tt_nodes,
    ) = tree
    ro = (M, cap, gamma, absorbing, eps, greedy_mode, n_actions)
    S = roots.shape[1]
    s, s2, nxt = np.empty(S, roots.dtype), np.empty(S, roots.dtype), np.empty(S, roots.dtype)
    rs, rn = np.empty(S, roots.dtype), np.empty(S, roots.dtype)
    mask = np.zeros(n_actions, np.bool_)
    G = np.empty(M)
    path_nodes = np.empty(H + 1, np.int32)
    path_actions = np.empty(H, np.int64)
    path_rewards = np.empty(H)
    for k in todo:
        misses_before = n_miss
        tt_keys[:] = -1
        n_nodes, calls, status = 0, 0, 0
        root, n_nodes = _node(sim_key(args, roots[k]), root_terminal[k], n_nodes, tree)
        for d in range(0 if root_terminal[k] else D):
            s[:] = roots[k]
            path_nodes[0] = root
            for h in range(1, H + 1):
                n, u = path_nodes[h - 1], U[k, d, h - 1]
                value = zero
                if rule == 0:  # RULE_ADMISSIBLE
                    value, n_miss = _q_row(
                        s, sim_key(args, s), qt_keys, qt_rows, q_rows, misses, n_miss, zero
                    )
                    _admissible(value, lam, eps_A, offset, u[0], u[1], mask)
                elif rule == 1:  # RULE_ALL
                    mask[:] = True
                else:  # RULE_ONE_RANDOM
                    mask[:] = False
                    mask[min(int(u[0] * n_actions), n_actions - 1)] = True
                for a in range(n_actions):  # (a) expand the new candidates
                    if mask[a] and child[n, a] == -1:
                        r, t = sim_step(args, s, a, u[5 + 2 * a], u[6 + 2 * a], nxt)
                        calls += 1
                        c, n_nodes = _node(sim_key(args, nxt), t, n_nodes, tree)
                        if c < 0:
                            status = 2  # FULL
                            break
                        child[n, a], edge_reward[n, a] = c, r
                if status == 2:
                    break
                if rule == 0:  # (b) Eq. 3
                    a = _argmax_ties(
                        ucb_scores(value, eta[n], mask, C, False), value, eta[n], False, u[2]
                    )
                else:
                    a = _argmax_ties(
                        ucb_scores(edge_value_sum[n], eta[n], mask, C, True),
                        edge_value_sum[n],
                        eta[n],
                        True,
                        u[2],
                    )
                r, t = sim_step(args, s, a, u[3], u[4], s2)
                calls += 1
                n2, n_nodes = _node(sim_key(args, s2), t, n_nodes, tree)
                if n2 < 0:
                    status = 2
                    break
                child[n, a], edge_reward[n, a] = n2, r
                path_nodes[h], path_actions[h - 1], path_rewards[h - 1] = n2, a, r
                if t:  # (c)
                    G[:] = r / (1.0 - gamma) if absorbing else 0.0
                else:
                    got, n_miss = _rollouts(
                        s2,
                        u,
                        5 + 2 * n_actions,
                        args,
                        ro,
                        (qt_keys, qt_rows, q_rows, q_best, g_keys, g_actions, misses, n_miss, zero),
                        G,
                        (rs, rn),
                    )
                    calls += got
                backup(
                    path_nodes,
                    path_actions,
                    path_rewards,
                    h,
                    G,
                    gamma,
                    node_visits,
                    node_value_sum,
                    node_terminations,
                    eta,
                    edge_value_sum,
                )
                s[:] = s2
                if t or n_miss - misses_before >= miss_limit:
                    break
            if status == 2 or n_miss - misses_before >= miss_limit:
                break
        if status == 0 and n_miss > misses_before:
            status = 1  # MISSED
        out_status[k], out_explored[k], out_calls[k] = status, n_nodes, calls
        out_action[k] = _root_action(eta[root], edge_value_sum[root], root_mode)
    return n_miss


@njit(cache=True)
def _root_action(eta, value_sum, mode):
    """refdop.agent.planner.root_action on one root: best mean return (mode 0) or most visits
    (mode 1, ties by mean return), lowest index on ties; -1 when no edge was visited."""
    best, best_eta, out = -np.inf, -1, -1
    for a in range(eta.shape[0]):
        if eta[a] == 0:
            continue
        v = value_sum[a] / eta[a]
        if mode == 0:
            if v > best:
                best, out = v, a
        elif eta[a] > best_eta or (eta[a] == best_eta and v > best):
            best, best_eta, out = v, eta[a], a
    return out
