"""Hand-built trees, checked on paper (in the style of OpenSpiel's mcts_test)."""

import math

import numpy as np
import pytest

from refdop.search import tree as T


def nodes_for(tr: T.Tree, keys, depth: int) -> np.ndarray:
    """The node of every key (node_of, the search's own door), growing the tree when it
    is full; states are zero rows."""
    out = []
    for k in keys:
        n = T.node_of(tr.kernel_arrays(), int(k), np.zeros(tr.state_size, np.int64), depth,
                      False)
        if n < 0:
            tr.reserve(1)
            n = T.node_of(tr.kernel_arrays(), int(k), np.zeros(tr.state_size, np.int64),
                          depth, False)
        out.append(n)
    return np.array(out)


def test_ucb_scores_on_paper():
    """Eq. 3: score = value + C sqrt(log(sum eta) / eta); unvisited first."""
    value = np.array([0.5, 0.2, 0.1, 9.0])
    eta = np.array([1, 3, 0, 5], np.int64)
    cand = np.array([True, True, True, False])
    s = T.ucb_scores(value, eta, cand, 0.7)
    log9 = math.log(9)
    assert s[0] == pytest.approx(0.5 + 0.7 * math.sqrt(log9 / 1))
    assert s[1] == pytest.approx(0.2 + 0.7 * math.sqrt(log9 / 3))
    assert s[2] == np.inf and s[3] == -np.inf
    assert T.select_action(value, eta, cand, 0.7, 0.0) == 2  # the unvisited one


def test_select_prefers_exploration_bonus_on_paper():
    """Eq. 3 with eta = (10, 1): 0.6 + 0.7 sqrt(log 11 / 10) = 0.936 <
    0.4 + 0.7 sqrt(log 11 / 1) = 1.526, so the rarely tried action wins."""
    value = np.array([0.6, 0.4])
    eta = np.array([10, 1], np.int64)
    assert T.select_action(value, eta, np.ones(2, bool), 0.7, 0.5) == 1
    assert T.select_action(value, eta, np.ones(2, bool), 0.0, 0.5) == 0  # C = 0: greedy


def test_log_of_one_visit_is_zero():
    """sum eta = 1: log(1) = 0, the bonus vanishes and the score is the value itself."""
    s = T.ucb_scores(np.array([0.3, 0.1]), np.array([1, 0], np.int64),
                     np.array([True, False]), 0.7)
    assert s[0] == 0.3


def test_ties_break_by_value_then_seeded_uniform():
    cand = np.ones(4, bool)
    eta = np.zeros(4, np.int64)  # all unvisited: every score is +inf
    value = np.array([0.1, 0.5, 0.5, 0.2])
    # by value first: actions 1 and 2 are left; u picks the floor(u * 2)-th of them
    assert T.select_action(value, eta, cand, 0.7, 0.0) == 1
    assert T.select_action(value, eta, cand, 0.7, 0.49) == 1
    assert T.select_action(value, eta, cand, 0.7, 0.5) == 2
    assert T.select_action(value, eta, cand, 0.7, 0.999) == 2
    # equal scores among visited actions, too
    eta = np.array([2, 2, 2, 2], np.int64)
    value = np.array([0.5, 0.5, 0.1, 0.5])
    picks = {T.select_action(value, eta, cand, 0.7, u) for u in np.linspace(0, 0.99, 30)}
    assert picks == {0, 1, 3}


def test_only_candidates_are_selected():
    cand = np.array([False, False, True])
    assert T.select_action(np.array([5.0, 4.0, -1.0]), np.array([0, 0, 7], np.int64),
                           cand, 0.7, 0.3) == 2


def test_backup_on_paper():
    """Two executed edges with rewards 0.5 and 0.25, leaf returns (1, 2), gamma 0.8:
    G_1 = 0.25 + 0.8 G = (1.05, 1.85); G_0 = 0.5 + 0.8 G_1 = (1.34, 1.98)."""
    tr = T.Tree(3, 1, 4)
    nodes = nodes_for(tr, [10, 11, 12], 0)
    path = nodes.astype(np.int32)
    actions = np.array([2, 0], np.int64)
    rewards = np.array([0.5, 0.25])
    T.backup(path, actions, rewards, 2, np.array([1.0, 2.0]), 0.8, tr.node_visits,
             tr.node_value_sum, tr.node_terminations, tr.eta, tr.edge_value_sum)
    assert tr.eta[path[0], 2] == 2 and tr.eta[path[1], 0] == 2
    assert tr.edge_value_sum[path[1], 0] == pytest.approx(1.05 + 1.85)
    assert tr.edge_value_sum[path[0], 2] == pytest.approx(1.34 + 1.98)
    assert list(tr.node_visits[:3]) == [2, 2, 2]
    assert list(tr.node_terminations[:3]) == [0, 0, 2]
    assert tr.node_value_sum[path[2]] == pytest.approx(3.0)
    n = tr.n_nodes
    assert np.array_equal(tr.node_visits[:n], tr.eta[:n].sum(1) + tr.node_terminations[:n])
    assert np.allclose(T.mean_values(tr.eta[path[0]], tr.edge_value_sum[path[0]]),
                       [0, 0, (1.34 + 1.98) / 2])


def test_transposition_table_grows_without_losing_data():
    tr = T.Tree(2, 1, capacity=2)
    keys = np.arange(0, 5000, 7, dtype=np.int64) * 1_000_003  # spread over the key space
    nodes = nodes_for(tr, keys[:3], 0)
    tr.eta[nodes[1], 1] = 42
    tr.edge_value_sum[nodes[2], 0] = 1.5
    all_nodes = nodes_for(tr, keys, 1)
    assert tr.capacity >= len(keys) and tr.n_nodes == len(keys)
    assert np.array_equal(all_nodes[:3], nodes)       # old keys keep their nodes
    assert np.array_equal(all_nodes, np.arange(len(keys)))  # node i = i-th distinct key
    assert tr.eta[nodes[1], 1] == 42 and tr.edge_value_sum[nodes[2], 0] == 1.5
    assert [tr.find(int(k)) for k in keys[::50]] == list(range(0, len(keys), 50))
    assert tr.find(-5 + 2**40) == T.NOT_FOUND
    assert np.all(tr.child[: tr.n_nodes] == T.UNEXPANDED)
    assert list(tr.node_depth[:4]) == [0, 0, 0, 1]  # a node keeps the depth it was made at
    tr.clear()
    assert tr.n_nodes == 0 and tr.find(int(keys[0])) == T.NOT_FOUND


def test_greedy_actions():
    tr = T.Tree(3, 1, 4)
    n = nodes_for(tr, [5, 6], 0)
    tr.eta[n[0]] = [2, 1, 0]
    tr.edge_value_sum[n[0]] = [1.0, 0.9, 0.0]  # means 0.5, 0.9 -> action 1
    out = np.empty(3, np.int64)
    T.greedy_actions(tr.kernel_arrays(), np.array([5, 6, 99], np.int64), out)
    assert list(out) == [1, -1, -1]
    tr.edge_value_sum[n[0]] = [1.8, 0.9, 5.0]  # means 0.9, 0.9: the lowest index
    assert T.greedy_edge(tr.eta[n[0]], tr.edge_value_sum[n[0]]) == 0


#: the root's child and edge-reward rows, which modes 0 and 1 do not read: none sampled
NO_EDGES = (np.full(4, -1, np.int32), np.full(4, np.nan))


def test_root_action_rules():
    """The planner's executed action (tree.root_action): mode 0 the best mean return,
    mode 1 the most visited edge, its ties broken by the mean; -1 with no visited edge."""
    eta = np.array([0, 3, 5, 5], np.int64)
    vsum = np.array([9.0, 6.0, 5.0, 7.5])  # means: -, 2.0, 1.0, 1.5
    assert T.root_action(eta, vsum, *NO_EDGES, 0) == 1
    assert T.root_action(eta, vsum, *NO_EDGES, 1) == 3
    assert T.root_action(np.zeros(4, np.int64), vsum, *NO_EDGES, 0) == -1
    assert T.root_action(np.zeros(4, np.int64), vsum, *NO_EDGES, 1) == -1
    assert T.root_action(np.array([1, 1, 0, 0], np.int64), np.array([0.5, 0.5, 9, 9]),
                         *NO_EDGES, 0) == 0


def test_root_action_by_reward_reads_every_sampled_edge():
    """Mode 'reward': the best latest-sample reward over the sampled edges, visited or not
    (ties to the lowest index); an edge never sampled does not count; -1 without any."""
    child = np.array([-1, 4, 7, 9], np.int32)
    reward = np.array([5.0, 0.25, 0.75, 0.75])  # edge 0 was never sampled: its 5.0 is stale
    assert T.root_action_by_reward(child, reward) == 2
    assert T.root_action_by_reward(np.full(4, -1, np.int32), reward) == -1
    assert T.root_action(np.ones(4, np.int64), np.zeros(4), child, reward, 2) == 2  # mode 2
