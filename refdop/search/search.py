"""Driving the search kernel from Python: one training search call, and planner decisions.

The search itself is refdop.search.kernel (read its docstring first). This module only
draws its uniforms, hands it the tree and the Q tables, adds the Q rows it reports
missing, grows the tree when it fills, and reads its records back:

    Search(sim, rule, params).run(s_t, lam, rng, q, rollout, qr)   one call UCT_DOP(s_t),
        on the run's persistent tree; returns the executed transitions (D^i's share)
    plan(...)                                                      K planner decisions,
        each on a fresh tree; returns the root actions and the counts

The candidate rules, by name, as the registry names them (refdop.algorithms):

    rule          candidates at a node             value term in Eq. 3     used by
    admissible    the admissible set of Eq. 2      Q(s, a)                 DOP, Q-CP
    all           every action                     mean backed-up return   vanilla-UCT
    one-random    one uniformly random action      mean backed-up return   random-UCT
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from refdop.errors import RefdopError
from refdop.search import kernel as K
from refdop.search.explored import ExploredStates
from refdop.search.tables import QRows, empty_table
from refdop.search.tree import Tree

#: rule name -> the kernel's code
RULES = {"admissible": K.RULE_ADMISSIBLE, "all": K.RULE_ALL, "one-random": K.RULE_ONE_RANDOM}
ROLLOUTS = {"random": K.ROLLOUT_RANDOM, "q": K.ROLLOUT_Q, "tree": K.ROLLOUT_TREE}
ROOT_MODES = {"mean": K.ROOT_MEAN, "visits": K.ROOT_VISITS, "reward": K.ROOT_REWARD}
MISS_BUFFER = 4096  # missing rows a kernel call records before the caller fills them


def candidate_rule(name: str) -> str:
    """`name` if it is a candidate rule, else one error line naming the rules."""
    if name not in RULES:
        raise RefdopError(f"candidate rule must be one of {', '.join(RULES)}, got {name!r}")
    return name


@dataclass
class Transitions:
    """A batch of transitions (s_t, a_t, s_{t+1}, r_{t+1}, terminal): arrays with length n."""

    states: np.ndarray       # [n, *state_shape]
    actions: np.ndarray      # int64 [n]
    rewards: np.ndarray      # float64 [n]
    next_states: np.ndarray  # [n, *state_shape]
    terminals: np.ndarray    # bool [n]

    def __len__(self) -> int:
        return len(self.actions)

    @classmethod
    def concat(cls, parts: list[Transitions], state_shape, state_dtype) -> Transitions:
        if not parts:
            e = np.empty((0, *state_shape), state_dtype)
            return cls(e, np.empty(0, np.int64), np.empty(0), e.copy(), np.empty(0, bool))
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("states", "actions", "rewards", "next_states", "terminals")))


@dataclass(frozen=True)
class SearchParams:
    """The meta-parameters one search call reads: a view of refdop.config.Config, whose
    fields document them (no defaults here, so that they have one home)."""

    H: int
    M: int
    C: float
    gamma: float
    eps_A: float
    eps_mode: str
    rollout_cap: int
    rollout_eps: float
    descents: int
    terminal: str
    keep_rollouts: bool

    @classmethod
    def from_config(cls, c, **overrides) -> SearchParams:
        """The view of Config `c`; `overrides` replace single fields (e.g. descents)."""
        if overrides:
            c = dataclasses.replace(c, **overrides)
        return cls(H=c.H, M=c.M, C=c.C, gamma=c.gamma, eps_A=c.eps_A, eps_mode=c.eps_mode,
                   rollout_cap=c.rollout_cap, rollout_eps=c.rollout_eps, descents=c.descents,
                   terminal=c.terminal, keep_rollouts=c.dataset_rollouts)

    def kernel(self, rule: str, lam: float, rollout: str, root: str = "mean",
               speculate: bool = False, fresh: bool = False, record: bool = True
               ) -> K.Params:
        """The kernel's Params for one call."""
        return K.Params(RULES[candidate_rule(rule)], float(lam), float(self.eps_A),
                        self.eps_mode == "offset", float(self.C), float(self.gamma), self.M,
                        self.rollout_cap, self.H, self.descents, self.terminal == "absorbing",
                        ROLLOUTS[rollout], float(self.rollout_eps), ROOT_MODES[root],
                        speculate, fresh, record)


def buffers(K_: int, p: SearchParams, S: int, record: bool) -> K.Buffers:
    """Zeroed kernel buffers for K_ decisions; the records sized for one call when
    `record`, else empty."""
    n_ex = p.descents * p.H if record else 0
    n_ro = n_ex * p.M * p.rollout_cap
    return K.Buffers(
        np.full(K_, -1, np.int64), np.zeros(K_, np.int64), np.zeros(K_, np.int64),
        np.zeros(K_, np.int64), np.zeros(K_, np.int64), np.ones(K_, np.int64),
        np.zeros((K_, S), np.int64), np.zeros((K_, p.H + 1), np.int32),
        np.zeros((K_, p.H), np.int64), np.zeros((K_, p.H)),
        np.zeros((n_ex, S), np.int64), np.zeros(n_ex, np.int64), np.zeros(n_ex),
        np.zeros((n_ex, S), np.int64), np.zeros(n_ex, np.bool_),
        np.zeros((n_ro, S), np.int64), np.zeros(n_ro, np.int64), np.zeros(n_ro),
        np.zeros((n_ro, S), np.int64), np.zeros(n_ro, np.bool_), np.zeros(n_ro, np.int64),
        np.zeros(7, np.int64), np.zeros((MISS_BUFFER, S), np.int64),
        np.zeros(MISS_BUFFER, np.int8))


def trace_arrays(p: SearchParams, A: int, S: int, on: bool) -> K.Trace:
    """Trace arrays [D, H, ...] of one call, or zero-size ones when `on` is False."""
    D, H = (p.descents, p.H) if on else (0, 0)
    return K.Trace(np.full((D, H), -1, np.int64), np.zeros((D, H, A)),
                   np.zeros((D, H, A), np.int64), np.zeros((D, H, A), np.bool_),
                   np.zeros((D, H, A), np.bool_), np.zeros((D, H, A)),
                   np.full((D, H), -1, np.int64), np.zeros((D, H, S), np.int64),
                   np.zeros((D, H)), np.zeros((D, H), np.bool_), np.zeros((D, H, p.M)),
                   np.zeros((D, H, p.H, p.M)))


def _fill(buf: K.Buffers, q: QRows | None, qr: QRows | None) -> None:
    """Add the rows the kernel reported missing (table 0: q, 1: qr); reset the record."""
    n = min(int(buf.counters[K.N_MISS]), MISS_BUFFER)
    states, table = buf.miss_states[:n], buf.miss_table[:n]
    for which, rows in ((0, q), (1, qr)):
        picked = states[table == which]
        if len(picked):
            if rows is None:
                raise RefdopError("the search needs Q rows, but no q_fn was given")
            rows.fill(picked)
    buf.counters[K.N_MISS] = 0


@dataclass
class SearchResult:
    """What one call returns. executed: the executed path(s), H transitions per descent,
    fewer at a terminal; rollouts: the roll-out transitions (recorded only with
    params.keep_rollouts); trace: the kernel's Trace of the call (with trace=True);
    uniforms: the call's U [D, H, row_width]; action: the root action
    (refdop.search.tree.root_action, mode 'mean'; -1 for a terminal root); counters: the
    call's own sim_calls, expansions, candidates (summed |A~|) and searched nodes."""

    executed: Transitions
    rollouts: Transitions
    trace: K.Trace | None = None
    uniforms: np.ndarray | None = None
    action: int = -1
    counters: dict | None = None


class Search:
    """The persistent search of one run: its tree, explored states and counters.

    Attributes:
        tree: refdop.search.tree.Tree, the statistics shared by all calls (keyed by the
            simulator's exact state key).
        explored: ExploredStates, the states the search explored: expanded children,
            executed steps and search roots, i.e. the states of the tree (the paper's
            x-axis; see PAPER_NOTES.md, "Explored states"), counted by `key_fn`.
        generated: ExploredStates, every state the search generated, roll-outs included.
        nodes_expanded: (node, action) expansions so far (one simulator step each).
        sim_calls: simulator steps so far (expansions, executions and roll-outs).
    """

    def __init__(self, sim, rule: str, params: SearchParams, key_fn=None, lookup_fn=None,
                 capacity: int = 4096):
        self.sim, self.rule, self.params = sim, candidate_rule(rule), params
        self.consts = sim.jit_kernels()
        self.key_fn = key_fn if key_fn is not None else sim.keys
        self.lookup_fn = lookup_fn if lookup_fn is not None else self.key_fn
        self.tree = Tree(sim.n_actions, sim.state_shape[0], capacity)
        self.explored = ExploredStates()
        self.generated = ExploredStates()
        self.nodes_expanded = 0
        self.sim_calls = 0
        self._cand_sum = self._cand_nodes = 0
        self._buf = buffers(1, params, sim.state_shape[0], record=True)
        self._empty = empty_table(sim.n_actions)

    def start_iteration(self) -> None:
        """Start counting new states and candidate-set sizes for a new iteration."""
        self._cand_sum = self._cand_nodes = 0
        self.explored.start_iteration()
        self.generated.start_iteration()

    def candidates_mean(self) -> float:
        """Mean candidate-set size |A~| over the nodes searched since start_iteration."""
        return self._cand_sum / self._cand_nodes if self._cand_nodes else 0.0

    def run(self, s_t: np.ndarray, lam: float, rng: np.random.Generator,
            q: QRows | None = None, rollout: str = "random", qr: QRows | None = None,
            trace: bool = False) -> SearchResult:
        """UCT_DOP(s_t, lambda, eps_A): `descents` descents of depth H from s_t.

        q: Q for Eq. 2 and 3 (the admissible rule); rollout: 'random', 'q' (greedy in
        qr, which defaults to q) or 'tree' (greedy in this search's own tree). The
        uniforms are one rng.random((descents, H, row_width)) per call.
        """
        p, sim = self.params, self.sim
        if self.rule == "admissible" and q is None:
            raise RefdopError("the admissible candidate rule needs q (Q_theta)")
        qr = q if qr is None else qr
        A, S = sim.n_actions, sim.state_shape[0]
        U = rng.random((1, p.descents, p.H, K.row_width(A, p.M, p.rollout_cap)))
        kp = p.kernel(self.rule, lam, rollout, record=True)
        buf, tr = self._buf, trace_arrays(p, A, S, trace)
        buf.counters[:] = 0
        buf.cur_d[0], buf.cur_h[0], buf.calls[0] = 0, 1, 0
        roots = np.ascontiguousarray(np.asarray(s_t, np.int64).reshape(1, S))
        before = self.tree.n_nodes
        while True:
            arrays = self.tree.kernel_arrays()  # anew: a grown tree has new arrays
            K.search(kp, self.consts, roots, np.zeros(1, np.int64), U,
                     q.table() if q is not None else self._empty,
                     qr.table() if qr is not None else self._empty, arrays, arrays, buf, tr)
            status = int(buf.status[0])
            if status == K.DONE:
                break
            if status == K.STOPPED:
                _fill(buf, q, qr)
            elif status == K.FULL:
                self.tree.reserve(2 * (A + 1))
        return self._collect(before, U[0], tr if trace else None)

    def _collect(self, before: int, U: np.ndarray, tr) -> SearchResult:
        """Counters, explored states and the records of the call just finished."""
        buf, c, tree = self._buf, self._buf.counters, self.tree
        self.sim_calls += int(c[K.SIM_CALLS])
        self.nodes_expanded += int(c[K.EXPANSIONS])
        self._cand_sum += int(c[K.CANDIDATES])
        self._cand_nodes += int(c[K.SEARCHED])
        new_states = tree.node_state[before:tree.n_nodes]
        keys = self.key_fn(new_states) if len(new_states) else np.empty(0, np.int64)
        self.explored.add(keys)
        self.generated.add(keys)
        n_gen = int(c[K.N_ROLLOUT])
        if n_gen:
            ro_keys = (buf.gen_keys[:n_gen] if self.key_fn is self.sim.keys
                       else self.key_fn(buf.ro_s2[:n_gen]))
            self.generated.add(ro_keys)
        n, m = int(c[K.N_EXEC]), int(c[K.N_ROLLOUT]) if self.params.keep_rollouts else 0
        ex = Transitions(buf.ex_s[:n].copy(), buf.ex_a[:n].copy(), buf.ex_r[:n].copy(),
                         buf.ex_s2[:n].copy(), buf.ex_t[:n].copy())
        ro = Transitions(buf.ro_s[:m].copy(), buf.ro_a[:m].copy(), buf.ro_r[:m].copy(),
                         buf.ro_s2[:m].copy(), buf.ro_t[:m].copy())
        counts = dict(sim_calls=int(c[K.SIM_CALLS]), expansions=int(c[K.EXPANSIONS]),
                      candidates=int(c[K.CANDIDATES]), searched=int(c[K.SEARCHED]))
        return SearchResult(ex, ro, tr, U, int(buf.action[0]), counts)


def plan(sim, rule: str, p: SearchParams, lam: float, roots: np.ndarray, U: np.ndarray,
         q: QRows | None, rollout: str, policy_tree: Tree | None, tree: Tree, root: str
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Tree]:
    """K planner decisions: a fresh search from every row of roots int64 [K, S] with its
    uniforms U [K, D, H, row_width], speculating on missing Q rows (kernel docstring)
    and running a decision again until it read only true rows. `tree` is the scratch
    tree, grown (and returned) when a decision fills it; `policy_tree` the tree whose
    greedy action the 'tree' roll-out reads. Returns (root actions, -1 where the root
    had no visited edge; explored states; simulator calls; the tree)."""
    A, S = sim.n_actions, sim.state_shape[0]
    consts = sim.jit_kernels()
    kp = p.kernel(rule, lam, rollout, root=root, speculate=True, fresh=True, record=False)
    buf = buffers(len(roots), p, S, record=False)
    tr = trace_arrays(p, A, S, False)
    empty = empty_table(A)
    todo = np.arange(len(roots), dtype=np.int64)
    while todo.size:
        buf.cur_d[todo], buf.cur_h[todo] = 0, 1
        buf.counters[K.N_MISS] = 0
        arrays = tree.kernel_arrays()
        table = q.table() if q is not None else empty
        K.search(kp, consts, roots, todo, U, table, table, arrays,
                 policy_tree.kernel_arrays() if policy_tree is not None else arrays, buf, tr)
        if buf.counters[K.N_MISS]:
            _fill(buf, q, q)
        if (buf.status[todo] == K.FULL).any():
            tree = Tree(A, S, 2 * tree.capacity)
        todo = todo[buf.status[todo] != K.DONE]
    return buf.action.copy(), buf.explored.copy(), buf.calls.copy(), tree
