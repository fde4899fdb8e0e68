"""refdop.exact: the transition table, Q*_gamma (Eq. 1's fixed point) and the evaluation's
finite-horizon optimum, each checked against an independent computation."""

import numpy as np
import pytest

import sims
from refdop import config as cfg
from refdop import exact
from refdop.agent.reference import OptimalPolicy
from refdop.errors import RefdopError
from refdop.experiment.evaluate import EVAL_CHILDREN, evaluate, start_states
from refdop.seeding import children, make_streams
from sims.nav import Nav, distance_sum


class TwoStates:
    """A hand-made MDP: s0 = [0] (start), s1 = [1] (terminal); action 0 stays, 1 switches.

    r = 1 on entering s1, 0.5 on entering s0. With gamma = 0.5, noise = 0.5 (P(b | a) =
    0.75 for b = a, 0.25 otherwise) and absorbing terminals (y = r / (1 - gamma) = 2 at s1):
        Q*(s0) = (11/7, 13/7), Q*(s1) = (13/7, 11/7)   (V*(s0) = 13/7 solves
        V = 0.75 * 2 + 0.25 (0.5 + 0.5 V)).
    Horizon 2: V_1(s0) = 0.75 + 0.25 * 0.5 = 0.875; V_2(s0) = 0.75 * 2 * 1 + 0.25 (0.5 +
    0.875) = 1.84375.
    """

    name = "two-states"
    n_actions = 2
    state_shape = (1,)
    Q_STAR = np.array([[11 / 7, 13 / 7], [13 / 7, 11 / 7]])

    def __init__(self, noise=0.5):
        self.noise = noise

    def all_states(self):
        return np.array([[1], [0]], np.int64)  # unsorted on purpose: the table sorts by key

    def start_states(self):
        return np.array([[0]], np.int64)

    def keys(self, states):
        return np.asarray(states, np.int64)[:, 0] * 7 + 3

    def is_terminal(self, state):
        return int(state[0]) == 1

    def step_batch_uniforms(self, states, actions, u):
        a = np.where(u[:, 0] < self.noise, np.minimum((u[:, 1] * 2).astype(np.int64), 1),
                     actions)
        nxt = np.where(a == 1, 1 - states[:, 0], states[:, 0])[:, None].astype(np.int64)
        return nxt, np.where(nxt[:, 0] == 1, 1.0, 0.5), nxt[:, 0] == 1


def noise_free_u(n):
    u = np.zeros((n, 2))
    u[:, 0] = 1.0
    return u


def expectimax(sim, s, n, memo):
    """V_n(s) by exhaustive expectimax on the simulator itself, with a transposition table
    keyed by (sim.key, n): max_a sum_b P[a, b] y(b), P = (1 - noise) I + noise / A."""
    if n == 0:
        return 0.0
    key = (sim.key(s), n)
    if key not in memo:
        A = sim.n_actions
        nxt, r, t = sim.step_batch_uniforms(np.repeat(s[None], A, 0), np.arange(A),
                                            noise_free_u(A))
        y = np.array([n * r[b] if t[b] else r[b] + expectimax(sim, nxt[b], n - 1, memo)
                      for b in range(A)])
        P = (1 - sim.noise) * np.eye(A) + sim.noise / A
        memo[key] = float((P @ y).max())
    return memo[key]


def sample_states(sim, rng):
    """10 states within 3 steps of the goal (so that n r counts), 10 drawn at random."""
    X = sim.all_states()
    if sim.name == "nav":
        near = np.array([distance_sum(s) <= 3 for s in X])
    else:
        near = sim.goal_distance()[tuple(X.T)] <= 3
    return np.concatenate([X[rng.choice(np.flatnonzero(near), 10, replace=False)],
                           X[rng.choice(len(X), 10, replace=False)]])


@pytest.mark.parametrize("task", ["nav", pytest.param("fetch", marks=pytest.mark.benchmark)])
def test_horizon_values_equal_brute_force_expectimax(task):
    sim = sims.make(task)
    finite = exact.solve_horizon(sim, 20)
    memo = {}
    for s in sample_states(sim, np.random.default_rng(7)):
        expectimax(sim, s, 3, memo)
    keys = np.array([k for k, _ in memo], np.int64)
    n = np.array([n for _, n in memo])
    idx = np.searchsorted(finite.table.keys, keys)
    want = np.array(list(memo.values()))
    assert (n == 3).sum() == 20 and len(memo) > 100  # V_1 and V_2 of reached states too
    np.testing.assert_allclose(finite.values[n, idx], want, rtol=0, atol=1e-12)


@pytest.mark.benchmark
@pytest.mark.parametrize("task, mode", [("nav", "absorbing"), ("nav", "mask"),
                                        ("fetch", "absorbing")])
def test_q_star_bellman_residual_independent_of_the_solver(task, mode):
    sim = sims.make(task)
    qs = exact.solve_q_star(sim, 0.8, mode)
    assert qs.residual < 1e-9 and qs.sweeps > 5
    X, q = qs.table.states, qs.q
    n, A = q.shape
    v = q.max(axis=1)
    y = np.empty((n, A))
    for b in range(A):  # s' from the simulator again, indexed by np.unique, not the table
        nxt, r, t = sim.step_batch_uniforms(X, np.full(n, b), noise_free_u(n))
        allk, inv = np.unique(np.concatenate([sim.keys(X), sim.keys(nxt)]), return_inverse=True)
        assert len(allk) == n
        target = r / (1 - 0.8) if mode == "absorbing" else r
        y[:, b] = np.where(t, target, r + 0.8 * v[inv[n:]])
    P = (1 - sim.noise) * np.eye(A) + sim.noise / A
    assert np.abs(y @ P.T - q).max() < 1e-9


def test_hand_made_mdp():
    sim = TwoStates()
    sol = exact.solve(sim, gamma=0.5, terminal="absorbing", horizon=2)
    np.testing.assert_allclose(sol.q_star.rows(np.array([[0], [1]])), TwoStates.Q_STAR,
                               rtol=0, atol=1e-9)
    idx = sol.q_star.table.index(np.array([[0]]))
    assert sol.finite.values[1, idx[0]] == 0.875 and sol.finite.values[2, idx[0]] == 1.84375
    assert sol.finite.mean_optimum == 1.84375
    assert sol.finite.actions(np.array([[0]]), 2).tolist() == [1]
    assert sol.q_star.table.terminal.tolist() == [False, True]  # rows sorted by key


@pytest.mark.parametrize("task", ["nav", "fetch"])
def test_optimal_policy_reaches_the_values_exactly_without_noise(task):
    sim = sims.make(task, noise=0.0)
    finite = exact.solve_horizon(sim, 20)
    seq = make_streams(5).evaluation
    starts = start_states(sim, 30, children(seq, len(EVAL_CHILDREN))[0])
    ev = evaluate(sim, OptimalPolicy(finite), 30, 20, seq)
    want = finite.values[20, finite.table.index(starts)]
    np.testing.assert_allclose(ev["episode_rewards"], want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("task", ["nav", "fetch"])
def test_optimal_policy_mean_reward_matches_the_values_with_noise(task):
    sim = sims.make(task)
    finite = exact.solve_horizon(sim, 20)
    seq = make_streams(11).evaluation
    starts = start_states(sim, 1000, children(seq, len(EVAL_CHILDREN))[0])
    policy = OptimalPolicy(finite)
    ev = evaluate(sim, policy, 1000, 20, seq)
    want = finite.values[20, finite.table.index(starts)]
    se = np.std(np.array(ev["episode_rewards"]) - want) / np.sqrt(1000)
    assert abs(ev["reward"] - want.mean()) < 4 * se + 1e-12
    assert policy.decisions == 1000 * 20 and policy.sim_calls == 0
    assert policy.states_explored == policy.decisions and policy.steps_to_go == 20


def test_mean_optimum_at_the_defaults():
    """The values the issue reported: about 19.2 (nav) and 12.1 (fetch)."""
    for task, want in (("nav", 19.2), ("fetch", 12.1)):
        c = cfg.preset(task)
        sol = exact.solve_config(sims.make(task, **cfg.sim_options(task, c)), c)
        assert abs(sol.finite.mean_optimum - want) < 0.05
        table = sol.q_star.table
        assert len(table.start_index) == table.n_states - 1  # all but the goal


@pytest.mark.parametrize("task", ["nav", "fetch"])
def test_one_step_to_go_takes_the_best_reward_lowest_index_on_ties(task):
    """V_1: y_1(s, b) = r(s, b) either way (1 r at a terminal s'), and the noise part does
    not depend on a, so the action is argmax_a r(s, a). nav's rows are full of exact ties
    (equal next states); fetch has rewards equal but for the last bit (pitch and yaw terms
    summed in another order), which 0.95 r + c may round together: there, within 1e-12."""
    finite = exact.solve_horizon(sims.make(task), 20)
    r = finite.table.reward
    if task == "nav":
        assert np.array_equal(finite.greedy[1], np.argmax(r, axis=1))
        assert (r == r.max(axis=1, keepdims=True)).sum(axis=1).max() > 1
    else:
        chosen = np.take_along_axis(r, finite.greedy[1][:, None].astype(np.int64), 1)[:, 0]
        assert np.abs(chosen - r.max(axis=1)).max() < 1e-12


def test_terminal_states_and_q_star_there():
    qs = exact.solve_q_star(sims.make("nav"))
    goal = np.flatnonzero(qs.table.terminal)
    assert len(goal) == 1
    # noop stays on the goal: y = 1 / (1 - 0.8) = 5, and 0.95 y + 0.05 mean(y) is the best
    assert np.argmax(qs.q[goal[0]]) == 0 and 4.9 < qs.q[goal[0], 0] < 5.0


def test_cache_reuses_and_separates_configurations():
    a = exact.solve_q_star(sims.make("nav"))
    assert exact.solve_q_star(sims.make("nav", obs_size=32)) is a  # pictures do not matter
    assert exact.solve_q_star(sims.make("nav"), 0.9) is not a
    other = exact.solve_q_star(sims.make("nav", targets=(0, 5, 10)))
    assert other is not a and not np.array_equal(other.table.keys, a.table.keys)
    assert exact.identity(sims.make("nav", noise=0.1)) != exact.identity(sims.make("nav"))
    assert exact.identity(sims.make("nav", reward="inverse")) != exact.identity(sims.make("nav"))
    assert exact.identity(sims.make("fetch", plant=(0.5, 0.0, 0.1, 0.35))) \
        != exact.identity(sims.make("fetch"))
    with pytest.raises(ValueError):
        a.q[0, 0] = 1.0  # cached solutions are read-only


def test_backup_kernel_jit_and_python_agree_bit_for_bit():
    t = exact.transitions(sims.make("nav"))
    rows = slice(1000, 1100)
    v = np.random.default_rng(0).random(t.n_states)
    outs = []
    for fn in (exact._backup, exact._backup.py_func):
        q, v_out, a = np.ones((100, t.n_actions)), np.empty(100), np.empty(100, np.int64)
        y_end = np.where(t.terminal_next[rows], 3.0, 0.0)
        res = fn(t.next[rows], t.reward[rows], t.terminal_next[rows], y_end, 0.8, 0.95,
                 0.05 / t.n_actions, v, q, v_out, a)
        outs.append((res, q, v_out, a))
    assert outs[0][0] == outs[1][0]
    for x, y in zip(outs[0][1:], outs[1][1:], strict=True):
        assert np.array_equal(x, y)


class Cut(Nav):
    """nav with one placement missing from all_states: a step can leave the enumeration."""

    def all_states(self):
        return super().all_states()[1:]

    def start_states(self):
        return self.all_states()[:5]


def test_handover_cannot_be_enumerated():
    for solver in (exact.solve, exact.transitions):
        with pytest.raises(RefdopError, match=r"^handover's state cannot be enumerated: ") as e:
            solver(sims.make("handover"))
        assert "\n" not in str(e.value)


def test_a_step_out_of_the_enumeration_is_an_error():
    with pytest.raises(RefdopError, match=r"reaches \[.*\], which all_states\(\) does not list"):
        exact.transitions(Cut())


def test_errors_are_one_clear_line():
    nav = sims.make("nav")
    for kw, what in ((dict(gamma=1.0), "gamma"), (dict(gamma=float("nan")), "gamma"),
                     (dict(gamma=True), "gamma"), (dict(terminal="zero"), "terminal"),
                     (dict(horizon=0), "horizon"), (dict(horizon=2.5), "horizon")):
        with pytest.raises(RefdopError, match=f"^{what} must be"):
            exact.solve(nav, **kw)
    finite = exact.solve_horizon(nav, 20)
    with pytest.raises(RefdopError, match=r"is not one of the 3360 enumerated states of nav"):
        finite.table.index(np.array([[0, 0, 1, 15, 12, 3]]))
    with pytest.raises(RefdopError, match=r"states must have shape \[K, 6\], got \(1, 5\)"):
        finite.table.index(np.zeros((1, 5), np.int64))
    with pytest.raises(RefdopError, match=r"steps_to_go must be an integer in \[1, 20\]"):
        finite.actions(nav.start_states()[:1], 21)
    with pytest.raises(RefdopError, match="simulator's noise 0.1 differs from the config's"):
        exact.solve_config(sims.make("nav", noise=0.1), cfg.preset("nav"))
    with pytest.raises(RefdopError, match="did not reach a residual below"):
        exact.q_star_values(finite.table, 0.8, "absorbing", max_sweeps=3)
