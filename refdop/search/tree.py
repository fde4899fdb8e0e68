"""The search tree as structure-of-arrays, with a transposition table (Sec. 3.2).

Layout, in the style of mctx (`N` = node capacity, `A` = number of actions):

    node_key          int64   [N]     state key of node i (Simulator.key)
    node_visits       int64   [N]     returns backed up through node i
    node_value_sum    float64 [N]     sum of those returns
    node_terminations int64   [N]     returns that started at node i (roll-outs from it)
    node_depth        int32   [N]     depth below the search root when node i was created
    node_terminal     bool    [N]     node i is a terminal state
    node_state        int64   [N, S]  the state of node i (the first one met with its key)
    child             int32   [N, A]  node reached by the latest sample of (i, a), or UNEXPANDED
    eta               int64   [N, A]  eta(s_i, a): returns backed up through edge (i, a)
    edge_value_sum    float64 [N, A]  sum of those returns
    edge_reward       float64 [N, A]  reward of the latest sample of (i, a)
    q                 float64 [N, A]  Q_theta(s_i, a) when node i was last searched
    candidate         bool    [N, A]  the candidate set when node i was last searched

Node i is the i-th distinct state key the tree has seen; ROOT = 0 is the first. A new
node gets zero statistics and no children; its `q`, `candidate` and `edge_reward`
rows hold what the search wrote into them (NaN, False, NaN in a tree never cleared),
and mean something only for a node that was searched, or an edge that was sampled.
Because nodes are keyed by state, statistics persist across search calls and
across iterations: eta(s, a) accumulates over the whole run, which is what the
UCB term of Eq. 3 counts (a transposition table; the paper's tree, merged on
equal states). Invariant: node_visits = eta.sum(1) + node_terminations.

The table `tt_keys`/`tt_nodes` (open addressing, linear probing, power-of-two
size, load <= 1/2) maps a key to its node. Everything grows by doubling when
full; growth copies every array, so no statistic is lost. `n_nodes` lives in a
1-element array, so that the search kernel can create nodes in place.

All kernels are @njit(cache=True), no fastmath, no globals: constants are
arguments. They run unchanged as plain Python under NUMBA_DISABLE_JIT=1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from refdop.errors import RefdopError

ROOT = 0
UNEXPANDED = -1
EMPTY_KEY = -1  # tt_keys slot that holds no key (state keys are >= 0)
NOT_FOUND = -1


@njit(cache=True)
def copy_into(dst, src):
    """dst[i] = src[i] for 1-D arrays of one length (a loop: NumPy's dst[:] = src would
    compile a shape check and its formatted error message into every caller)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True)
def _slot(key, mask):
    """Home slot of `key`: xor-fold the high bits in (no multiply, so no overflow)."""
    return (key ^ (key >> 21) ^ (key >> 42)) & mask


@njit(cache=True)
def tt_find(tt_keys, tt_nodes, key):
    """Node of `key`, or NOT_FOUND."""
    mask = tt_keys.shape[0] - 1
    i = _slot(key, mask)
    while tt_keys[i] != -1:  # -1 is EMPTY_KEY; kernels use literals, never module globals
        if tt_keys[i] == key:
            return tt_nodes[i]
        i = (i + 1) & mask
    return -1  # NOT_FOUND


@njit(cache=True)
def _tt_put(tt_keys, tt_nodes, key, node):
    mask = tt_keys.shape[0] - 1
    i = _slot(key, mask)
    while tt_keys[i] != -1:
        i = (i + 1) & mask
    tt_keys[i] = key
    tt_nodes[i] = node


@njit(cache=True)
def tt_rebuild(node_key, n_nodes, tt_keys, tt_nodes):
    """Fill an empty table with nodes 0..n_nodes-1 (used when the table grows)."""
    for n in range(n_nodes):
        _tt_put(tt_keys, tt_nodes, node_key[n], n)


class TreeArrays(NamedTuple):
    """The arrays of a Tree as the search kernel takes them (the module docstring has
    their layout); n_nodes int64 [1] holds the count of nodes in use."""

    node_key: np.ndarray
    node_visits: np.ndarray
    node_value_sum: np.ndarray
    node_terminations: np.ndarray
    node_depth: np.ndarray
    node_terminal: np.ndarray
    node_state: np.ndarray
    child: np.ndarray
    eta: np.ndarray
    edge_value_sum: np.ndarray
    edge_reward: np.ndarray
    q: np.ndarray
    candidate: np.ndarray
    tt_keys: np.ndarray
    tt_nodes: np.ndarray
    n_nodes: np.ndarray


@njit(cache=True)
def node_of(tr, key, state, depth, terminal):
    """The node of `key`, created with zero statistics (and `state`, `depth`, `terminal`)
    when the tree has none yet; -1 when the tree is full."""
    return find_or_add(tr.node_key, tr.node_visits, tr.node_value_sum, tr.node_terminations,
                       tr.node_depth, tr.node_terminal, tr.node_state, tr.child, tr.eta,
                       tr.edge_value_sum, tr.tt_keys, tr.tt_nodes, tr.n_nodes, key, state,
                       depth, terminal)


@njit(cache=True)
def find_or_add(node_key, node_visits, node_value_sum, node_terminations, node_depth,
                node_terminal, node_state, child, eta, vsum, tt_keys, tt_nodes, n_nodes, key,
                state, depth, terminal):
    """node_of on TreeArrays' fields one by one, for loops that create many nodes:
    reading a tuple's field costs a reference-count pair each time, a local array none."""
    n = tt_find(tt_keys, tt_nodes, key)
    if n >= 0:
        return n
    n = n_nodes[0]
    if n == node_key.shape[0]:
        return -1
    n_nodes[0] = n + 1
    node_key[n], node_depth[n], node_terminal[n] = key, depth, terminal
    node_visits[n], node_value_sum[n], node_terminations[n] = 0, 0.0, 0
    copy_into(node_state[n], state)
    for a in range(child.shape[1]):  # what the search reads of a node (module docstring)
        child[n, a], eta[n, a], vsum[n, a] = -1, 0, 0.0
    _tt_put(tt_keys, tt_nodes, key, n)
    return n


@njit(cache=True)
def clear(tr):
    """Empty the tree (every node is zeroed again when node_of creates it)."""
    tr.tt_keys[:] = -1
    tr.n_nodes[0] = 0


@njit(cache=True)
def root_action(eta_row, value_sum_row, child_row, reward_row, mode):
    """The action a planner executes after its search, from the root's edges:

        mode 0 ('mean'):   argmax_a  sum of returns(root, a) / eta(root, a)   over visited a
        mode 1 ('visits'): argmax_a  eta(root, a), ties broken by the mean return
        mode 2 ('reward'): root_action_by_reward(child_row, reward_row)

    eta_row int64 [A], value_sum_row float64 [A], child_row int32 [A], reward_row
    float64 [A] (mode 2 reads only the last two). Ties left to the lowest action index;
    -1 when no edge was visited (a terminal root).
    """
    if mode == 2:
        return root_action_by_reward(child_row, reward_row)
    best, best_eta, out = -np.inf, -1, -1
    for a in range(eta_row.shape[0]):
        if eta_row[a] == 0:
            continue
        v = value_sum_row[a] / eta_row[a]
        if mode == 0:
            if v > best:
                best, out = v, a
        elif eta_row[a] > best_eta or (eta_row[a] == best_eta and v > best):
            best, best_eta, out = v, eta_row[a], a
    return out


@njit(cache=True)
def root_action_by_reward(child_row, reward_row):
    """The root action of mode 2 ('reward', not the paper's: a reading its text allows):

        argmax_a  r(root, a)   over every sampled edge (child != UNEXPANDED)

    r(root, a) = edge_reward, the reward of (root, a)'s latest sample: step (a) samples
    every candidate once, so this reads the rewards the expansion paid for, which Eq. 3
    and the modes above ignore (with every action a candidate, one-step lookahead's
    choice). child_row int32 [A], reward_row float64 [A]; ties to the lowest index; -1
    when no edge was sampled (a terminal root)."""
    best, out = -np.inf, -1
    for a in range(child_row.shape[0]):
        if child_row[a] != UNEXPANDED and reward_row[a] > best:
            best, out = reward_row[a], a
    return out


@njit(cache=True)
def greedy_edge(eta_row, value_sum_row):
    """The tree policy at a node: the visited edge with the best mean backed-up return
    (lowest index on ties), or -1 when none is visited."""
    out, best = -1, -np.inf
    for a in range(eta_row.shape[0]):
        if eta_row[a] > 0:
            v = mean_return(value_sum_row[a], eta_row[a])
            if v > best:
                best, out = v, a
    return out


@njit(cache=True)
def greedy_action(tr, key):
    """greedy_edge at the node of `key`, or -1 when the state is unseen."""
    n = tt_find(tr.tt_keys, tr.tt_nodes, key)
    return greedy_edge(tr.eta[n], tr.edge_value_sum[n]) if n >= 0 else -1


@njit(cache=True)
def mean_return(value_sum, eta):
    """The mean backed-up return of an edge, value_sum / eta, and 0 while eta = 0.

    The one home of this rule: Eq. 3's value term for the UCT baselines, their greedy
    policy and the DOT export all read it from here.
    """
    return value_sum / eta if eta > 0 else 0.0


@njit(cache=True)
def _value_of(values, eta_row, a, is_sum):
    """The value term of action a: Q (values[a]) or the mean return of edge a."""
    return mean_return(values[a], eta_row[a]) if is_sum else values[a]


@njit(cache=True, error_model="numpy")
def ucb_scores(values, eta_row, candidate, C, is_sum=False):
    """Eq. 3, Sec. 3.2, the optimistic score of every action.

        e(a)     = C * sqrt(log(sum_a' eta(s, a')) / eta(s, a))
        score(a) = value(a) + e(a)

    value(a) is values[a] = Q_theta(s, a) for DOP, or, with is_sum, the mean
    backed-up return values[a] / eta(s, a) of the UCT baselines (values = the edge
    value sums). eta_row int64 [A]; candidate bool [A]. The sum runs over all
    actions. Unvisited candidates (eta = 0) score +inf, so they go first;
    non-candidates score -inf. log(1) = 0: with one visit in total the bonus is 0,
    and every other candidate is unvisited anyway. Returns float64 [A].

    The loop has no branches and never divides by 0 (denominators are max(eta, 1)),
    so LLVM vectorises it and plain Python computes the same bits.
    """
    total = 0
    for a in range(eta_row.shape[0]):
        total += eta_row[a]
    # math.log is libm's log both jitted and in plain Python; np.log's SIMD loop can
    # differ from it in the last bit, which would break JIT parity.
    log_total = math.log(total) if total > 0 else 0.0
    out = np.empty(eta_row.shape[0], np.float64)
    for a in range(eta_row.shape[0]):
        n = max(float(eta_row[a]), 1.0)
        v = _value_of(values, eta_row, a, is_sum)
        sc = v + C * np.sqrt(log_total / n)
        sc = np.inf if eta_row[a] == 0 else sc
        out[a] = sc if candidate[a] else -np.inf
    return out




@njit(cache=True)
def _argmax_ties(scores, values, eta_row, is_sum, u):
    """argmax of scores; ties break by value, then by the floor(u * n_ties)-th tie.

    The first pass finds the best score; only tied actions (rare, but all of them while
    every candidate is unvisited) are looked at again.
    """
    best, first = -np.inf, -1
    for a in range(scores.shape[0]):
        if scores[a] > best:
            best, first = scores[a], a
    best_v, n_ties, top = -np.inf, 0, first
    for a in range(first, scores.shape[0]):
        if scores[a] == best:
            v = _value_of(values, eta_row, a, is_sum)
            if v > best_v:
                best_v, n_ties, top = v, 1, a
            elif v == best_v:
                n_ties += 1
    if n_ties <= 1:
        return top
    pick = min(int(u * n_ties), n_ties - 1)
    for a in range(top, scores.shape[0]):
        if scores[a] == best and _value_of(values, eta_row, a, is_sum) == best_v:
            if pick == 0:
                return a
            pick -= 1
    return -1  # unreachable: the candidate set is never empty


@njit(cache=True)
def select_action(value, eta_row, candidate, C, u):
    """a* = argmax_{a in A~} value(a) + C sqrt(log(sum_a eta) / eta(a)) (Eq. 3, Sec. 3.2).

    value float64 [A] is Q_theta(s, .) (DOP); eta_row int64 [A]; candidate bool [A],
    never all False. Ties break by value (Q), then by `u`, a uniform in [0, 1) drawn by
    the caller from its seeded Generator: the floor(u * n_ties)-th tied action in index
    order. Unvisited candidates score +inf (taken first). Returns the action index.
    """
    return _argmax_ties(ucb_scores(value, eta_row, candidate, C, False), value, eta_row,
                        False, u)


@njit(cache=True)
def select_action_mean(value_sum_row, eta_row, candidate, C, u):
    """select_action with the mean backed-up return value_sum / eta as the value term
    (vanilla-UCT and random-UCT; 0 for unvisited actions)."""
    return _argmax_ties(ucb_scores(value_sum_row, eta_row, candidate, C, True), value_sum_row,
                        eta_row, True, u)


@njit(cache=True)
def mean_values(eta_row, value_row):
    """Mean backed-up return per action, 0 where eta = 0 (the baselines' value term)."""
    out = np.empty(eta_row.shape[0], np.float64)
    for a in range(eta_row.shape[0]):
        out[a] = _value_of(value_row, eta_row, a, True)
    return out


@njit(cache=True)
def backup(path_nodes, path_actions, path_rewards, h, leaf_returns, gamma,
           node_visits, node_value_sum, node_terminations, eta, edge_value_sum):
    """Back up M leaf returns along the executed path (UCT backup, Sec. 3.2).

    path_nodes int32 [>= h+1], path_actions int64 [>= h], path_rewards float64 [>= h];
    the leaf is path_nodes[h]; leaf_returns float64 [M] are the discounted roll-out
    returns from it. For k = h-1 .. 0:

        G_k = r_{k+1} + gamma * G_{k+1},   eta(n_k, a_k) += 1, edge sum += G_k

    for each of the M returns, and every node on the path counts the visits.
    """
    m = leaf_returns.shape[0]
    g = leaf_returns.copy()
    leaf = path_nodes[h]
    node_terminations[leaf] += m
    node_visits[leaf] += m
    for j in range(m):
        node_value_sum[leaf] += g[j]
    for k in range(h - 1, -1, -1):
        n, a = path_nodes[k], path_actions[k]
        for j in range(m):
            g[j] = path_rewards[k] + gamma * g[j]
            edge_value_sum[n, a] += g[j]
            node_value_sum[n] += g[j]
        eta[n, a] += m
        node_visits[n] += m


@njit(cache=True)
def greedy_actions(tr, keys, out):
    """greedy_action of every key int64 [K] into out int64 [K] (the UCT baselines' policy)."""
    for k in range(keys.shape[0]):
        out[k] = greedy_action(tr, keys[k])


_NODE_ARRAYS = (("node_key", np.int64, -1), ("node_visits", np.int64, 0),
                ("node_value_sum", np.float64, 0.0), ("node_terminations", np.int64, 0),
                ("node_depth", np.int32, 0), ("node_terminal", np.bool_, False))
_STATE_ARRAY = ("node_state", np.int64, 0)
_EDGE_ARRAYS = (("child", np.int32, UNEXPANDED), ("eta", np.int64, 0),
                ("edge_value_sum", np.float64, 0.0), ("edge_reward", np.float64, np.nan),
                ("q", np.float64, np.nan), ("candidate", np.bool_, False))


class Tree:
    """The search statistics of one run, or of one planner decision (module docstring).

    The arrays are public and documented above; the first `n_nodes` are in use.
    `kernel_arrays()` hands them to the search kernel, which creates nodes in place;
    `reserve(extra)` grows the tree between kernel calls.
    """

    def __init__(self, n_actions: int, state_size: int, capacity: int = 1024):
        if n_actions < 1 or state_size < 1 or capacity < 1:
            raise RefdopError(f"n_actions, state_size and capacity must be >= 1, got "
                              f"{n_actions}, {state_size}, {capacity}")
        self.n_actions, self.state_size = int(n_actions), int(state_size)
        self._count = np.zeros(1, np.int64)
        self._alloc(int(capacity))

    @property
    def n_nodes(self) -> int:
        return int(self._count[0])

    def _alloc(self, capacity: int) -> None:
        n = self.n_nodes
        old = {name: getattr(self, name) for name, _, _ in _NODE_ARRAYS + _EDGE_ARRAYS
               + (_STATE_ARRAY,) if hasattr(self, name)}
        for name, dtype, fill in _NODE_ARRAYS:
            setattr(self, name, np.full(capacity, fill, dtype))
        self.node_state = np.zeros((capacity, self.state_size), np.int64)
        for name, dtype, fill in _EDGE_ARRAYS:
            setattr(self, name, np.full((capacity, self.n_actions), fill, dtype))
        for name, arr in old.items():
            getattr(self, name)[:n] = arr[:n]
        tt_size = 1 << max(4, int(2 * capacity - 1).bit_length())  # >= 2 * capacity
        self.tt_keys = np.full(tt_size, EMPTY_KEY, np.int64)
        self.tt_nodes = np.full(tt_size, NOT_FOUND, np.int32)
        tt_rebuild(self.node_key, n, self.tt_keys, self.tt_nodes)

    @property
    def capacity(self) -> int:
        return self.node_key.shape[0]

    def reserve(self, extra: int) -> None:
        """Make room for `extra` more nodes, doubling (and copying) as often as needed."""
        need = self.n_nodes + extra
        if need > self.capacity:
            cap = self.capacity
            while cap < need:
                cap *= 2
            self._alloc(cap)

    def clear(self) -> None:
        clear(self.kernel_arrays())

    def kernel_arrays(self) -> TreeArrays:
        return TreeArrays(self.node_key, self.node_visits, self.node_value_sum,
                          self.node_terminations, self.node_depth, self.node_terminal,
                          self.node_state, self.child, self.eta, self.edge_value_sum,
                          self.edge_reward, self.q, self.candidate, self.tt_keys,
                          self.tt_nodes, self._count)

    def find(self, key: int) -> int:
        """Node of `key`, or NOT_FOUND."""
        return int(tt_find(self.tt_keys, self.tt_nodes, np.int64(key)))

    def arrays(self) -> dict[str, np.ndarray]:
        """The used part of every statistic, keyed by the names of the module docstring."""
        n = self.n_nodes
        names = [name for name, _, _ in _NODE_ARRAYS + (_STATE_ARRAY,) + _EDGE_ARRAYS]
        return {name: getattr(self, name)[:n].copy() for name in names}
