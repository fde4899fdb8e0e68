"""Planted-bug variants of the example adapters, each with the case that must catch it.

A mutant is one exact source replacement in an adapter (the original snippet must occur
exactly once, so a mutant can never silently become the original), and the oracle case
whose failure names the bug. A mutant of a `search.*` case is planted in
examples/oracle_adapter_search.py, one of `PLANTED_IN` in the module it names (a module of
examples/oracle_from_spec.py, for stages the example adapter lacks), every other one in
examples/oracle_adapter.py. tests/test_oracle_mutants.py runs them.
"""

from __future__ import annotations

import pathlib
import sys
import types

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
ADAPTER = EXAMPLES / "oracle_adapter.py"
SEARCH_ADAPTER = EXAMPLES / "oracle_adapter_search.py"
FROM_SPEC = EXAMPLES / "oracle_from_spec.py"  # the outside implementation, and its modules:
FROM_SPEC_MODULES = tuple(sorted(EXAMPLES.glob("oracle_from_spec_*.py")))
ADAPTERS = (ADAPTER, SEARCH_ADAPTER, FROM_SPEC)

#: name -> (original snippet, planted bug, the case that must fail)
MUTANTS = {
    # Eq. 3
    "eta_off_by_one": (
        "C * math.sqrt(math.log(total) / eta[a])", "C * math.sqrt(math.log(total) / (eta[a] + 1))",
        "eq3.q.random"),
    "log0_guard_log1p": ("math.log(total)", "math.log(total + 1)", "eq3.q.one_visit"),
    "unvisited_not_infinite": (
        "elif eta[a] == 0:\n            out.append(math.inf)",
        "elif eta[a] == 0:\n            out.append(value_term(values, eta, a, mean))",
        "eq3.mean.zero_counts"),
    "tie_break_reversed": (
        "return tied[min(int(u * len(tied)), len(tied) - 1)]",
        "return tied[::-1][min(int(u * len(tied)), len(tied) - 1)]", "eq3.q.ties"),
    "ties_ignore_value": (
        "tied = [a for a in tied if value_term(values, eta, a, mean) == top]", "tied = tied",
        "eq3.q.zero_counts"),
    # Eq. 2
    "eq2_strict_inequality": ("v >= threshold", "v > threshold", "eq2.offset.boundary"),
    "eq2_no_argmax_union": ("v >= threshold or v == top", "v >= threshold",
                            "eq2.offset.all_negative"),
    "eq2_first_argmax_only": (
        "mask = [v >= threshold or v == top for v in q]",
        "mask = [v >= threshold or a == q.index(top) for a, v in enumerate(q)]",
        "eq2.offset.argmax_ties"),
    "eq2_extra_from_all_actions": (
        "mask[outside[min(int(u_pick * len(outside)), len(outside) - 1)]] = True",
        "mask[min(int(u_pick * len(mask)), len(mask) - 1)] = True", "eq2.probability.extra"),
    "eq2_extra_at_equality": ('if mode == "probability" and u_extra < eps:',
                              'if mode == "probability" and u_extra <= eps:',
                              "eq2.probability.no_extra"),
    # the TD target, Adam
    "td_terminal_not_absorbing": (
        'return r / (1.0 - gamma) if mode == "absorbing" else r', "return r", "td.absorbing"),
    "td_mask_bootstraps": ("    if terminal:\n", '    if terminal and mode == "absorbing":\n',
                           "td.mask"),
    "adam_no_bias_correction": (
        "m_hat = m[i] / (1 - b1 ** t)\n        v_hat = v[i] / (1 - b2 ** t)",
        "m_hat = m[i]\n        v_hat = v[i]", "adam.plain"),
    "adam_eps_inside_sqrt": ("(math.sqrt(v_hat) + eps)", "math.sqrt(v_hat + eps)",
                             "adam.tiny_grads"),
    "adam_clip_ignored": ("return clip / norm if clip > 0 and norm > clip else 1.0",
                          "return 1.0", "adam.clip"),
    # nav
    "nav_swap_allowed": ("d[i] == d[j] or (d[i] == p[j] and d[j] == p[i])", "d[i] == d[j]",
                         "sim.nav.swaps"),
    "nav_one_round": ("        d = [p[i] if i in back else d[i] for i in range(3)]",
                      "        return [p[i] if i in back else d[i] for i in range(3)]",
                      "sim.nav.chain"),
    "nav_index_priority": (
        "    while True:\n        back = [i for i in range(3) if d[i] != p[i] and any(\n"
        "            d[i] == d[j] or (d[i] == p[j] and d[j] == p[i]) for j in range(3) "
        "if j != i)]\n        if not back:\n            return d\n"
        "        d = [p[i] if i in back else d[i] for i in range(3)]\n",
        "    for i in range(3):  # pairs in index order, each sent back at once\n"
        "        for j in range(i + 1, 3):\n"
        "            if d[i] == d[j] or (d[i] == p[j] and d[j] == p[i]):\n"
        "                d[i], d[j] = p[i], p[j]\n    return d\n",
        "sim.nav.collisions"),
    "nav_noise_at_equality": ("if u0 < noise:", "if u0 <= noise:", "sim.nav.noise"),
    "nav_walls_wrap": ("return cell if not (0 <= r < 4 and 0 <= c < 4) else 4 * r + c",
                       "return (4 * r + c) % 16", "sim.nav.walls"),
    "nav_image_one_picture": (
        "img[j, r * c:(r + 1) * c, col * c:(col + 1) * c][shape] = 255",
        "img[:, r * c:(r + 1) * c, col * c:(col + 1) * c][:, shape] = 255 * np.eye(\n"
        "                3, dtype=np.uint8)[j, :, None]", "obs.nav"),
    # fetch
    "fetch_noise_at_equality": ('if u0 < p["noise"]:', 'if u0 <= p["noise"]:',
                                "sim.fetch.noise"),
    "fetch_no_rejection": ("if not valid[n[0], n[1], n[2], n[3]]:", "if False:",
                           "sim.fetch.rejected"),
    "fetch_obstacle_unsaturated": ("min(1.0, do / 0.4)", "do / 0.4", "sim.fetch.random"),
    # the Q-network and its update
    "pool_last_maximum": ("arg = win.argmax(-1)", "arg = 3 - win[..., ::-1].argmax(-1)",
                          "nn.grads.pool_ties"),
    "relu_grad_one_at_zero": ('* (c["z"] > 0)', '* (c["z"] >= 0)', "nn.grads.relu_zero"),
    "input_u8_in_float64": (
        "return (u8.astype(np.float32) / np.float32(255)).astype(np.float64)",
        "return u8 / 255.0", "nn.forward.u8_input"),
    "flatten_channels_last": ("feat = pool.reshape(B, -1)",
                              "feat = pool.transpose(0, 2, 3, 1).reshape(B, -1)",
                              "nn.forward.small64"),
    "conv_flipped_kernel": ('w["conv.w"].reshape(F, C, 9)',
                            'w["conv.w"][:, :, ::-1, ::-1].reshape(F, C, 9)',
                            "nn.forward.stride2_odd64"),
    "loss_without_half": ("float(diff @ diff) / (2 * B)", "float(diff @ diff) / B",
                          "nn.grads.small64"),
    "update_frozen_targets": ('next_q, _ = forward(w, to_input(D["next_obs_u8"][i]), s)',
                              'next_q, _ = forward(_weights(x, "theta0."), '
                              'to_input(D["next_obs_u8"][i]), s)', "update.absorbing"),
    "update_new_rows_first": ('np.concatenate([x[f"before.{f}"], x[f"new.{f}"]])',
                              'np.concatenate([x[f"new.{f}"], x[f"before.{f}"]])',
                              "update.mask"),
    "update_clip_ignored": ("adam_run(w, batches(), p)",
                            'adam_run(w, batches(), {**p, "grad_clip": 0.0})', "update.clip"),
    # handover (examples/oracle_from_spec_sims.py: PLANTED_IN)
    "handover_open_hand_releases": (
        "        i, v = HO_SET_ACTIONS[a]\n        s[i] = v\n",
        "        i, v = HO_SET_ACTIONS[a]\n        s[i] = v\n"
        "        if v == 1 and s[HOLDER] == (1 if i == ROPEN else 2):\n"
        "            s[HOLDER] = 0\n", "sim.handover.held"),
    # the search (examples/oracle_adapter_search.py)
    "search_eq2_uniforms_swapped": (
        'admissible(v, p["lam"], p["eps_A"], p["eps_mode"], u[0], u[1])',
        'admissible(v, p["lam"], p["eps_A"], p["eps_mode"], u[1], u[0])', "search.dop.probability"),
    "search_offset_without_eps": (
        'threshold = lam * top + eps if mode == "offset" else lam * top', "threshold = lam * top",
        "search.dop.offset"),
    "search_ties_ignore_value": ("    tied = tied[v[tied] == v[tied].max()]\n", "",
                                 "search.ties_value"),
    "search_tie_break_reversed": ("return int(tied[min(int(u * len(tied)), len(tied) - 1)])",
                                  "return int(tied[::-1][min(int(u * len(tied)), len(tied) - 1)])",
                                  "search.ties_u"),
    "search_unvisited_not_infinite": ("out[eta == 0] = math.inf", "out[eta == 0] = v[eta == 0]",
                                      "search.unvisited"),
    "search_log_sum_over_candidates": ("total = int(eta.sum())", "total = int(eta[mask].sum())",
                                       "search.log_sum"),
    "search_bonus_eta_off_by_one": ("C * np.sqrt(L / np.maximum(eta, 1))",
                                    "C * np.sqrt(L / (eta + 1))", "search.bonus"),
    "search_log1p": ("L = math.log(total) if total > 0 else 0.0", "L = math.log(total + 1)",
                     "search.log_one"),
    "search_counts_descents": (
        '            t["eta"][n][a] += M\n            t["node_visits"][n] += M\n',
        '            t["eta"][n][a] += 1\n            t["node_visits"][n] += 1\n', "search.backup"),
    "search_path_node_counted_once": (
        "        for n, a, r, _ in reversed(path):\n",
        "        seen = {leaf}\n        for n, a, r, _ in reversed(path):\n"
        '            t["node_visits"][n] -= M if n in seen else 0\n            seen.add(n)\n',
        "search.revisit"),
    "search_terminal_root_searched": ('for d in range(D if not tr.n["node_terminal"][n0] else 0):',
                                      "for d in range(D):", "search.terminal_root"),
    "search_terminal_leaf_zero": ('G, ro = [self.V(r)] * p["M"], []', 'G, ro = [0.0] * p["M"], []',
                                  "search.terminal_descent"),
    "search_mask_as_absorbing": (
        'return r / (1.0 - self.p["gamma"]) if self.p["terminal"] == "absorbing" else 0.0',
        'return r / (1.0 - self.p["gamma"])', "search.terminal_mask"),
    "search_rollout_terminal_value_missing": ("g += c * self.V(r)", "g += 0.0",
                                              "search.rollout_absorbing"),
    "search_rollout_eps_at_equality": ('if u[b] < p["rollout_eps"]:',
                                       'if u[b] <= p["rollout_eps"]:', "search.rollout_eps"),
    "search_random_rollout_ignores_eps": (
        'if u[b] < p["rollout_eps"]:', 'if u[b] < p["rollout_eps"] and p["rollout"] != "random":',
        "search.rollout_random"),
    "search_child_first_sample": (
        't["child"][n][st["a"]], t["edge_reward"][n][st["a"]] = n2, st["r"]', "pass",
        "search.child_latest"),
    "search_expansion_uniforms_by_rank": (
        '        for b in np.flatnonzero(st["mask"]).tolist():\n'
        '            if t["child"][n][b] == -1:\n'
        '                sb, rb, tb = self.step(s, b, u[5 + 2 * b], u[6 + 2 * b])\n',
        '        for i, b in enumerate(np.flatnonzero(st["mask"]).tolist()):\n'
        '            if t["child"][n][b] == -1:\n'
        '                sb, rb, tb = self.step(s, b, u[5 + 2 * i], u[6 + 2 * i])\n',
        "search.expansion_noise"),
    "search_executed_node_first": (
        '        t, calls = tr.n, 1 + len(st["ro"])\n',
        '        t, calls = tr.n, 1 + len(st["ro"])\n        tr.node(st["s2"], h, st["t"])\n',
        "search.node_order"),
    "search_random_uct_one_draw_per_node": (
        "mask[min(int(u[0] * A), A - 1)] = True",
        'mask[self.__dict__.setdefault("drawn", {}).setdefault(n, min(int(u[0] * A), A - 1))] '
        "= True", "search.random_uct"),
    "search_calls_without_expansions": ("                calls += 1\n", "", "search.vanilla_uct"),
    "search_tree_cleared_between_calls": (
        "            action, explored, calls, trace, _ = s.call(root, U[k], k, False)\n",
        "            s.tree = Tree(s.task)\n"
        "            action, explored, calls, trace, _ = s.call(root, U[k], k, False)\n",
        "search.persistent"),
    "search_rollout_reads_q": ('self.qr = Table(x, "qr", self.task) if "qr.keys" in x else self.q',
                               "self.qr = self.q", "search.qr_table"),
    "search_fill_shared_as_own_table": (
        'self.qr = Table(x, "qr", self.task) if "qr.keys" in x else self.q',
        'self.qr = Table(x, "qr" if "qr.keys" in x else "q", self.task)', "search.fill_shared"),
    "search_fill_sorted_by_key": (
        "batch = [k for i, k in enumerate(keys) if k not in keys[:i] and k not in self.present]",
        "batch = sorted({k for k in keys if k not in self.present})", "search.fill_rows"),
    "search_tree_rollout_unknown_action_zero": (
        "                a = policy.greedy(self.key(x))\n",
        "                a = policy.greedy(self.key(x))\n"
        "                a = 0 if a is None else a\n",
        "search.tree_rollout"),
    "search_planner_tree_kept": ("                s.tree = Tree(s.task)\n", "",
                                 "search.planner.dop"),
    "search_root_action_by_mean": ('    if mode == "mean":\n', "    if True:\n",
                                   "search.planner.uct"),
    "search_planner_terminal_action_drawn": (
        '        for f, v in (("action", action), ("explored", explored), ("calls", calls)):\n',
        '        if p["mode"] == "planner" and action < 0:  # the action a planner executes\n'
        "            action = min(int(U[k][0, 0, 0] * s.A), s.A - 1)\n"
        '        for f, v in (("action", action), ("explored", explored), ("calls", calls)):\n',
        "search.planner.terminal"),
    "search_terminal_value_of_reward_one": (
        'return r / (1.0 - self.p["gamma"]) if self.p["terminal"] == "absorbing" else 0.0',
        'return 1.0 / (1.0 - self.p["gamma"]) if self.p["terminal"] == "absorbing" else 0.0',
        "search.fetch_terminal"),
}
#: mutants planted in a module of the outside implementation (examples/oracle_from_spec*.py)
PLANTED_IN = {"handover_open_hand_releases": EXAMPLES / "oracle_from_spec_sims.py"}


def adapter_of(name: str | None) -> pathlib.Path:
    """The file mutant `name` is planted in (None: the main adapter)."""
    if name in PLANTED_IN:
        return PLANTED_IN[name]
    return SEARCH_ADAPTER if name is not None and MUTANTS[name][2].startswith("search.") \
        else ADAPTER


def source(name: str | None = None, adapter: pathlib.Path | None = None) -> str:
    """The original source of mutant `name`'s adapter (or of `adapter`)."""
    return (adapter or adapter_of(name)).read_text()


def mutant_source(name: str) -> str:
    """The adapter's source with mutant `name` planted (ValueError unless it occurs once)."""
    old, new, _ = MUTANTS[name]
    text = source(name)
    if text.count(old) != 1:
        raise ValueError(f"mutant {name}: its snippet occurs {text.count(old)} times in "
                         f"{adapter_of(name).name}, expected once")
    return text.replace(old, new)


def _module(path: pathlib.Path, text: str, name: str) -> types.ModuleType:
    mod = types.ModuleType(name)
    mod.__file__ = str(path)
    exec(compile(text, f"{path}[{name}]", "exec"), mod.__dict__)
    return mod


def load(name: str | None = None, adapter: pathlib.Path | None = None) -> types.ModuleType:
    """An adapter as a module: the original (name None; `adapter`, default the main one)
    or mutant `name` planted in its adapter. A mutant of one of oracle_from_spec.py's
    modules comes as oracle_from_spec.py whose `main` runs with the mutated module in
    place of the original (oracle_from_spec.py imports its modules by name)."""
    path = adapter or adapter_of(name)
    text = source(adapter=path) if name is None else mutant_source(name)
    if path not in FROM_SPEC_MODULES:
        return _module(path, text, f"{path.stem}_{name or 'original'}")
    helper = _module(path, text, path.stem)
    outer = load(adapter=FROM_SPEC)
    run = outer.main

    def main(argv=None):
        saved = {k: sys.modules.pop(k) for k in list(sys.modules)
                 if k.startswith("oracle_from_spec")}
        sys.modules[path.stem] = helper
        try:
            return run(argv)
        finally:
            for k in [k for k in sys.modules if k.startswith("oracle_from_spec")]:
                del sys.modules[k]
            sys.modules.update(saved)

    outer.main = main
    return outer
