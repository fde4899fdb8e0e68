"""Can DOP's network represent Q*_gamma at all? Supervised regression on the exact Q.

    python benchmarks/q_capacity.py --task fetch [--states 4000] [--passes 20] [--set obs_size=16]

DOP's Q_theta ranks actions about as well as chance on fetch (docs/study-learning-fetch.md).
That can be the data (40 on-policy transitions an iteration, bootstrapped targets) or the
representation (the image, the network). This script removes the first: it trains the
very network DOP trains (same config: image size, filters, hidden units, Adam, lr,
batch size) by Eq. 1's L2 loss on *exact* targets y = Q*_gamma(s, a) (refdop.exact), for
random (state, action) pairs of states drawn uniformly from every state, and reports on
held-out states what the run reports against Q*: the mean absolute error, the rank
correlation per state, Eq. 2's recall of an optimal action, the greedy action's regret
and its share of optimal actions. The network that cannot fit Q* here cannot learn it
by DOP's TD updates either; one that fits it here shows that the data are at fault.

Seeds: the states and the network's initialisation come from --seed (default 100, a
held-out seed).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from refdop import config as cfg  # noqa: E402
from refdop.exact import solve_q_star  # noqa: E402
from refdop.experiment.diagnostics import diagnose_config  # noqa: E402
from refdop.experiment.harness import make_sim  # noqa: E402
from refdop.nn import Adam, QNetwork  # noqa: E402
from refdop.nn.images import to_float_obs  # noqa: E402


def fit(task: str, config: cfg.Config, n_states: int, passes: int, seed: int) -> dict:
    sim = make_sim(task, config)
    rng = np.random.default_rng(seed)
    q_star = solve_q_star(sim, config.gamma, config.terminal)
    everything = sim.all_states()
    pick = rng.choice(len(everything), size=min(len(everything), n_states + n_states // 4),
                      replace=False)
    states = everything[pick]
    train, test = states[:n_states], states[n_states:]
    obs_train = to_float_obs(sim.observe_batch_u8(train))
    obs_test = to_float_obs(sim.observe_batch_u8(test))
    y_train = q_star.rows(train)
    net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions,
                   conv_filters=config.conv_filters, hidden=config.hidden, rng=rng)
    opt = Adam(net.params, lr=config.lr, beta1=config.beta1, beta2=config.beta2,
               eps=config.adam_eps, grad_clip=config.grad_clip)
    before = diagnose_config(net.q_values(obs_test), q_star.rows(test), config,
                             config.iterations)
    t0, steps, losses = time.perf_counter(), 0, []
    A, B = sim.n_actions, config.batch_size
    for _ in range(passes):
        # every state once per pass, each with one action drawn uniformly
        order = rng.permutation(len(train))
        actions = rng.integers(0, A, size=len(train))
        for k in range(0, len(order) - B + 1, B):
            idx = order[k:k + B]
            loss, grads = net.loss_and_grads(obs_train[idx], actions[idx],
                                             y_train[idx, actions[idx]].astype(np.float64))
            opt.step(grads)
            losses.append(loss)
            steps += 1
    after = diagnose_config(net.q_values(obs_test), q_star.rows(test), config,
                            config.iterations)
    return dict(task=task, obs=sim.obs_shape, train=len(train), test=len(test),
                steps=steps, seconds=time.perf_counter() - t0,
                loss=float(np.mean(losses[-50:])) if losses else float("nan"),
                before=before, after=after)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, choices=("nav", "fetch"))
    p.add_argument("--states", type=int, default=4000)
    p.add_argument("--passes", type=int, default=20)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    config = cfg.with_overrides(cfg.preset(args.task), args.set)
    r = fit(args.task, config, args.states, args.passes, args.seed)
    print(f"{r['task']}: obs {r['obs']}, {r['train']} training states, {r['test']} held out; "
          f"{r['steps']} Adam steps in {r['seconds']:.1f} s; final loss {r['loss']:.4f}")
    print("| network | MAE | rank corr. | Eq. 2 recall | greedy regret | greedy optimal |")
    print("|---|---|---|---|---|---|")
    for name in ("before", "after"):
        d = r[name]
        print(f"| {name} training | {d.mae:.3f} | {d.spearman:.3f} | {d.recall:.0%} | "
              f"{d.regret:.3f} | {d.greedy_optimal:.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
