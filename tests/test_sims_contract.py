"""The simulator contract (sims.base.Simulator), one test per promise, on every task.

Each task's own rules (nav's collisions and reward, fetch's kinematics, handover's
reach and contact, the scripted experts) are in tests/test_nav.py, test_fetch.py and
test_handover.py; what every simulator promises is here:

- `reset` draws from `start_states()` (uniformly) where that is enumerable;
- `step`, `step_batch` and `step_batch_uniforms` are one transition, and equal the
  registered kernels called one by one from Python (sims.base.sim_step, sim_key,
  sim_terminal), which the jitted batch kernels inline;
- a seed fixes a trajectory; the noise of Sec. 4.1 is its documented rule, and its
  rate is `noise` (5 sigma); `step` leaves its input alone;
- keys are unique non-negative int64, `n_states` = |all_states()|; `terminal`
  agrees with the step's flag; pictures and feature blocks have their layout;
- the jitted kernels equal their plain-Python bodies (`py_func`, and the whole
  package under NUMBA_DISABLE_JIT=1) bit for bit;
- bad actions and bad uniforms get one error line; `sims` imports without refdop.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from functools import cache

import numpy as np
import pytest

import sims
from sims import base
from sims.errors import SimulatorError

TASKS = sorted(sims.TASKS)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@cache
def sim(task: str, noise: float = 0.05):
    return sims.make(task, noise=noise)


def executed_action(s, actions, u):
    """The action each row executes (sims.base): min(floor(u1 A), A - 1) when u0 < noise."""
    A = s.n_actions
    repl = np.minimum((u[:, 1] * A).astype(np.int64), A - 1)
    return np.where(u[:, 0] < s.noise, repl, actions)


@cache
def cases(task: str, n_walk: int = 1500, seed: int = 0):
    """(states [n, S], actions [n], u [n, 2]): transitions that reach every branch of a
    step. Walks from `reset` (the scripted expert, where there is one, taking a share of
    the steps drawn per walk, so that walks reach terminal states; a quarter of the
    steps forced into the noise branch; three steps on after a terminal state), and,
    where the state space is small enough to step whole (nav), random states of
    all_states() with random actions, and transitions into and out of every terminal
    state."""
    s_ = sim(task)
    rng = np.random.default_rng(seed)
    expert = getattr(s_, "expert_action", None)
    states, actions, us = [], [], []
    while len(states) < n_walk:
        s, left, p_expert = s_.reset(rng), -1, rng.uniform(0.5, 1.0)
        for _ in range(int(rng.integers(5, 100))):
            a = (expert(s) if expert is not None and rng.random() < p_expert
                 else int(rng.integers(s_.n_actions)))
            u = rng.random(2)
            if rng.random() < 0.25:
                u[0] *= s_.noise
            states.append(s)
            actions.append(a)
            us.append(u)
            s, _, t = s_.step_batch_uniforms(s[None], np.array([a]), u[None])
            s, t = s[0], bool(t[0])
            left = 3 if t and left < 0 else left - 1
            if left == 0:
                break
    states, actions, us = np.stack(states), np.array(actions, np.int64), np.stack(us)
    every = s_.all_states()
    if every is not None:
        k = 1500
        term = every[s_.terminals(every)]
        states = np.concatenate([states, every[rng.integers(0, len(every), k)], term])
        actions = np.concatenate([actions, rng.integers(0, s_.n_actions, k + len(term))])
        us = np.concatenate([us, rng.random((k + len(term), 2))])
    if every is not None and len(every) * s_.n_actions <= 10**6:
        # (state, action) pairs whose noise-free step enters a terminal state
        allA = np.tile(np.arange(s_.n_actions), len(every))
        every_s = np.repeat(every, s_.n_actions, 0)
        _, _, t = sim(task, 0.0).step_batch_uniforms(every_s, allA,
                                                     np.full((len(allA), 2), 0.5))
        into = np.flatnonzero(t)[:300]
        states = np.concatenate([states, every_s[into]])
        actions = np.concatenate([actions, allA[into]])
        us = np.concatenate([us, np.full((len(into), 2), 0.999)])
    return (np.ascontiguousarray(states, np.int64), actions, us)


def assert_same(x, y):
    """Two (next states, rewards, terminals) triples, rewards bit for bit."""
    (s, r, t), (s2, r2, t2) = x, y
    np.testing.assert_array_equal(s, s2)
    np.testing.assert_array_equal(t, t2)
    bad = np.flatnonzero(np.asarray(r, np.float64).view(np.int64)
                         != np.asarray(r2, np.float64).view(np.int64))
    assert bad.size == 0, f"rewards differ at {bad[:5]}: {r[bad[:5]]} vs {r2[bad[:5]]}"


@pytest.mark.parametrize("task", TASKS)
def test_cases_reach_every_kind_of_transition(task):
    """The transitions the tests below compare include noisy ones, terminal ones and
    steps from terminal states."""
    s = sim(task)
    states, actions, u = cases(task)
    _, _, t = s.step_batch_uniforms(states, actions, u)
    assert (u[:, 0] < s.noise).sum() >= 100
    assert t.sum() >= 20 and s.terminals(states).sum() >= 5


@pytest.mark.parametrize("task", TASKS)
def test_step_and_step_batch_are_one_transition(task):
    s = sim(task)
    states, actions, u = cases(task)
    before = states.copy()
    nxt, rew, term = s.step_batch_uniforms(states, actions, u)
    assert nxt.dtype == np.int64 and nxt.shape == states.shape
    assert rew.dtype == np.float64 and term.dtype == np.bool_
    assert np.all((rew >= 0.0) & (rew <= 1.0))
    # step_batch draws u = rng.random((K, 2)); step draws rng.random(2)
    assert_same(s.step_batch(states, actions, np.random.default_rng(7)),
                s.step_batch_uniforms(states, actions,
                                      np.random.default_rng(7).random((len(states), 2))))
    for k in range(0, len(states), 23):
        s2, r, t = s.step(states[k], int(actions[k]), np.random.default_rng(k))
        row = s.step_batch_uniforms(states[k:k + 1], actions[k:k + 1],
                                    np.random.default_rng(k).random((1, 2)))
        assert_same((s2[None], np.array([r]), np.array([t])), row)
        assert isinstance(r, float) and isinstance(t, bool)
    np.testing.assert_array_equal(states, before)  # no path modifies its input
    keys = s.keys(nxt)
    assert keys.dtype == np.int64
    np.testing.assert_array_equal(s.terminals(nxt), term)  # terminal() is the step's flag
    for k in range(0, len(states), 97):
        assert s.key(nxt[k]) == keys[k] and s.is_terminal(nxt[k]) == term[k]


REGISTRY_CALLS = """
import sys
import numpy as np
from sims import base
from sims.nav import Nav
s = Nav()
x = s.reset(np.random.default_rng(0))
if sys.argv[1] == "batch":  # the batch kernel compiles (and caches) nav_key's overload
    print(s.keys(x[None])[0])
else:  # then nav_key itself, called from Python
    print(base.sim_key(s.jit_kernels(), x))
"""


@pytest.fixture(scope="module")
def registry_calls(tmp_path_factory):
    """nav_key called from Python in a fresh process after another process cached the
    batch kernel that inlines it (a fresh NUMBA_CACHE_DIR, so that only these two small
    kernels compile): (the batch's output, the direct call's completed process)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path_factory.mktemp("numba"))}
    run = [sys.executable, "-c", REGISTRY_CALLS]
    batch = subprocess.run(run + ["batch"], env=env, capture_output=True, text=True,
                           timeout=300, cwd=ROOT, check=True)
    direct = subprocess.run(run + ["direct"], env=env, capture_output=True, text=True,
                            timeout=300, cwd=ROOT)
    return batch.stdout, direct


@pytest.mark.benchmark
def test_kernels_called_from_python_after_the_batch_kernels(registry_calls):
    """A kernel cached by way of the batch kernels (sims.base's overloads) must still be
    callable from Python: it crashed the interpreter (requests-tests.md, 1)."""
    batch, direct = registry_calls
    assert direct.returncode == 0, f"exit {direct.returncode}: {direct.stderr[-300:]}"
    assert direct.stdout == batch


@pytest.mark.parametrize("task", TASKS)
def test_the_registry_dispatch_equals_the_jitted_batch_kernels(task, registry_calls):
    """sim_step, sim_key, sim_terminal from Python (the registry's dispatch) against the
    batch kernels that inline them, one transition at a time, bit for bit."""
    _, direct = registry_calls
    if direct.returncode != 0:  # calling them here would crash the whole test run
        pytest.fail("the kernels cannot be called from Python (requests-tests.md, 1)")
    s = sim(task)
    consts = s.jit_kernels()
    states, actions, u = cases(task)
    batch = s.step_batch_uniforms(states, actions, u)
    one = np.empty((len(states), *s.state_shape), np.int64)
    r1, t1 = np.empty(len(states)), np.empty(len(states), np.bool_)
    for k in range(len(states)):
        r1[k], t1[k] = base.sim_step(consts, states[k], int(actions[k]), u[k, 0], u[k, 1],
                                     one[k])
    assert_same(batch, (one, r1, t1))
    np.testing.assert_array_equal(s.keys(one), [base.sim_key(consts, x) for x in one])
    np.testing.assert_array_equal(t1, [base.sim_terminal(consts, x) for x in one])


@pytest.mark.parametrize("task", TASKS)
def test_noise_is_the_documented_replacement(task):
    """With u0 < noise the executed action is min(floor(u1 A), A - 1); otherwise a: the
    noisy step equals the noise-free step of the executed action, exactly."""
    s, quiet = sim(task), sim(task, 0.0)
    states, actions, u = cases(task)
    a = executed_action(s, actions, u)
    assert (a != actions).sum() >= 50
    assert_same(s.step_batch_uniforms(states, actions, u),
                quiet.step_batch_uniforms(states, a, np.random.default_rng(0).random(u.shape)))


@pytest.mark.parametrize("task", TASKS)
def test_noise_rate_within_five_sigma(task):
    """Against the noise-free simulator on the same (state, action): the outcome differs
    with probability p_i = noise m_i / A, m_i the actions whose noise-free outcome
    differs from a_i's."""
    s, quiet = sim(task), sim(task, 0.0)
    A, n = s.n_actions, 8000
    pool, _, _ = cases(task)
    rng = np.random.default_rng(14)
    states = pool[rng.integers(0, len(pool), n)]
    actions = rng.integers(0, A, n)
    clean, _, _ = quiet.step_batch(states, actions, rng)
    every, _, _ = quiet.step_batch(np.repeat(states, A, 0), np.tile(np.arange(A), n), rng)
    m = (every.reshape(n, A, -1) != clean[:, None]).any(-1).sum(-1)
    noisy, _, _ = s.step_batch(states, actions, rng)
    observed = int((noisy != clean).any(-1).sum())
    p = s.noise * m / A
    expected, sd = p.sum(), math.sqrt((p * (1 - p)).sum())
    assert expected > 100  # enough to tell 0.05 from 0.04 or 0.06
    assert abs(observed - expected) <= 5 * sd, (observed, expected, sd)


@pytest.mark.parametrize("task", TASKS)
def test_a_seed_fixes_the_trajectory(task):
    s = sim(task)

    def run(seed):
        rng = np.random.default_rng(seed)
        x, out = s.reset(rng), []
        for a in np.random.default_rng(seed + 1).integers(0, s.n_actions, 60):
            x, r, t = s.step(x, int(a), rng)
            out.append((*x.tolist(), r, t))
            if t:
                x = s.reset(rng)
        batch = s.step_batch(np.stack([s.reset(rng) for _ in range(50)]),
                             rng.integers(0, s.n_actions, 50), rng)
        return out, [v.tolist() for v in batch]

    assert run(4) == run(4)
    assert run(4) != run(5)
    x = s.reset(np.random.default_rng(9))
    kids = [s.step(x, 1, np.random.default_rng(3)) for _ in range(2)]  # branching
    np.testing.assert_array_equal(kids[0][0], kids[1][0])
    assert kids[0][1:] == kids[1][1:]


@pytest.mark.parametrize("task", TASKS)
def test_reset_draws_uniformly_from_the_start_states(task):
    s = sim(task)
    rng = np.random.default_rng(1)
    n = 6000
    draws = np.stack([s.reset(rng) for _ in range(n)])
    assert draws.dtype == np.int64 and draws.shape == (n, *s.state_shape)
    assert not s.terminals(draws).any()  # Delta never starts at the goal
    starts = s.start_states()
    if starts is None:
        return
    assert starts.dtype == np.int64 and starts.shape[1:] == s.state_shape
    assert not s.terminals(starts).any()
    start_keys = s.keys(starts)
    assert np.isin(s.keys(draws), start_keys).all()
    # uniform over the rows: each state component's histogram is the rows' one (5 sigma)
    for j in range(starts.shape[1]):
        values = np.unique(starts[:, j])
        if len(values) < 2:
            continue
        p = (starts[:, j][:, None] == values).mean(0)
        got = (draws[:, j][:, None] == values).sum(0)
        sd = np.sqrt(n * p * (1 - p))
        assert np.all(np.abs(got - n * p) <= 5 * sd + 1e-9), (j, got, n * p)


@pytest.mark.parametrize("task", TASKS)
def test_the_state_space_and_its_keys(task):
    s = sim(task)
    every = s.all_states()
    if every is None:  # keys still tell the states met apart
        states, _, _ = cases(task)
        uniq = np.unique(states, axis=0)
        keys = s.keys(uniq)
        assert keys.min() >= 0 and len(np.unique(keys)) == len(uniq)
        assert s.start_states() is None
        return
    assert every.dtype == np.int64 and every.shape[1:] == s.state_shape
    assert len(np.unique(every, axis=0)) == len(every)
    keys = s.keys(every)
    assert keys.dtype == np.int64 and keys.min() >= 0
    assert len(np.unique(keys)) == len(every)  # one key per state
    assert s.n_states == len(every)
    assert np.isin(s.keys(s.start_states()), keys).all()
    # the state space is closed under the step
    states, actions, u = cases(task)
    nxt, _, _ = s.step_batch_uniforms(states, actions, u)
    assert np.isin(s.keys(nxt), keys).all()
    assert s.terminals(every).sum() >= 1


@pytest.mark.parametrize("task", TASKS)
def test_feature_blocks_cover_the_state_ranges(task):
    s = sim(task)
    blocks = s.feature_blocks()
    assert blocks and len({b[0] for b in blocks}) == len(blocks)
    cols = [b[1] for b in blocks]
    assert len(set(cols)) == len(cols) and all(0 <= c < s.state_shape[0] for c in cols)
    states, actions, u = cases(task)
    nxt, _, _ = s.step_batch_uniforms(states, actions, u)
    every = s.all_states()
    pool = np.concatenate([states, nxt] + ([] if every is None else [every]))
    for name, col, size in blocks:
        v = pool[:, col]
        assert size >= 1 and v.min() >= 0 and v.max() < size, (name, v.min(), v.max(), size)


@pytest.mark.parametrize("task", TASKS)
def test_pictures(task):
    s = sim(task)
    states, _, _ = cases(task)
    few = states[:: max(1, len(states) // 12)][:12]
    o = s.observe_u8(few[0])
    assert o.dtype == np.uint8 and o.shape == s.obs_shape and len(s.obs_shape) == 3
    batch = s.observe_batch_u8(few)
    assert batch.dtype == np.uint8 and batch.shape == (len(few), *s.obs_shape)
    np.testing.assert_array_equal(batch, np.stack([s.observe_u8(x) for x in few]))
    assert len({b.tobytes() for b in batch}) > 1
    frame = s.render_rgb(few[0])
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert min(frame.shape[:2]) >= 64


@pytest.mark.parametrize("task", TASKS)
def test_jitted_kernels_equal_their_python_bodies(task):
    """Each registered kernel's py_func (its body as Python, its helpers jitted) against
    the jitted batch kernels on the same inputs, bit for bit."""
    s = sim(task)
    consts = s.jit_kernels()
    step, key, terminal = base._KERNELS[type(consts)]
    states, actions, u = cases(task)
    pick = np.arange(0, len(states), 3)
    jit = s.step_batch_uniforms(states[pick], actions[pick], u[pick])
    py = (np.full((len(pick), *s.state_shape), -7, np.int64), np.empty(len(pick)),
          np.empty(len(pick), np.bool_))
    for j, k in enumerate(pick):
        py[1][j], py[2][j] = step.py_func(consts, states[k], int(actions[k]), u[k, 0],
                                          u[k, 1], py[0][j])
    assert_same(jit, py)
    np.testing.assert_array_equal(s.keys(jit[0]), [key.py_func(consts, x) for x in jit[0]])
    np.testing.assert_array_equal(s.terminals(jit[0]),
                                  [terminal.py_func(consts, x) for x in jit[0]])


PLAIN = """
import importlib.abc, json, sys


class NoRefdop(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "refdop" or name.startswith("refdop."):
            raise ImportError("sims must not import " + name)
        return None


sys.meta_path.insert(0, NoRefdop())
import numpy as np
import sims
z = np.load(sys.argv[1])
out = {}
for task in sims.TASKS:
    s = sims.make(task)
    st, a, u = z[task + '/s'], z[task + '/a'], z[task + '/u']
    nxt, r, t = s.step_batch_uniforms(st, a, u)
    out.update({task + '/next': nxt, task + '/r': r, task + '/t': t,
                task + '/keys': s.keys(nxt), task + '/term': s.terminals(nxt),
                task + '/obs': s.observe_u8(nxt[0])})
np.savez(sys.argv[2], **out)
print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'refdop')))
"""


@pytest.fixture(scope="module")
def plain_python(tmp_path_factory):
    """Every task's case transitions stepped in one process under NUMBA_DISABLE_JIT=1,
    with every import of refdop refused: (inputs, outputs, refdop modules loaded)."""
    d = tmp_path_factory.mktemp("plain")
    inputs = {}
    for task in TASKS:
        states, actions, u = cases(task)
        pick = np.random.default_rng(2).choice(len(states), 300, replace=False)
        term = np.flatnonzero(sim(task).step_batch_uniforms(states, actions, u)[2])[:30]
        pick = np.union1d(pick, term)
        inputs.update({task + "/s": states[pick], task + "/a": actions[pick],
                       task + "/u": u[pick]})
    np.savez(d / "in.npz", **inputs)
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    res = subprocess.run([sys.executable, "-c", PLAIN, str(d / "in.npz"), str(d / "out.npz")],
                         env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    loaded = json.loads(res.stdout.strip().splitlines()[-1])
    return inputs, dict(np.load(d / "out.npz")), loaded


@pytest.mark.parametrize("task", TASKS)
def test_plain_python_package_equals_jitted(task, plain_python):
    inputs, py, _ = plain_python
    s = sim(task)
    nxt, r, t = s.step_batch_uniforms(inputs[task + "/s"], inputs[task + "/a"],
                                      inputs[task + "/u"])
    assert_same((py[task + "/next"], py[task + "/r"], py[task + "/t"]), (nxt, r, t))
    np.testing.assert_array_equal(py[task + "/keys"], s.keys(nxt))
    np.testing.assert_array_equal(py[task + "/term"], t)
    np.testing.assert_array_equal(py[task + "/obs"], s.observe_u8(nxt[0]))
    assert t.sum() >= 10 and not t.all()


def test_sims_imports_and_runs_without_refdop(plain_python):
    """sims is a package of its own: with every import of refdop refused, the process
    above built every task and stepped it (and refdop.errors re-exports the sims'
    error class, not the other way round)."""
    _, py, loaded = plain_python
    assert loaded == []
    assert all(len(py[task + "/next"]) >= 300 for task in TASKS)
    from refdop import errors

    assert errors.SimulatorError is SimulatorError


@pytest.mark.parametrize("task", TASKS)
def test_bad_actions_and_uniforms_get_one_error_line(task):
    s = sim(task)
    x = s.reset(np.random.default_rng(0))
    A = s.n_actions
    for bad in (-1, A):
        with pytest.raises(SimulatorError, match=rf"\[0, {A - 1}\], got {bad}") as e:
            s.step(x, bad, np.random.default_rng(0))
        assert "\n" not in str(e.value)
    states = np.stack([x, x])
    with pytest.raises(SimulatorError, match=rf"\[0, {A - 1}\], got -1\.\.{A}") as e:
        s.step_batch_uniforms(states, np.array([-1, A]), np.zeros((2, 2)))
    assert "\n" not in str(e.value)
    for u in (np.zeros((2, 3)), np.zeros(2), np.zeros((3, 2))):
        with pytest.raises(SimulatorError, match=r"u must have shape \(2, 2\)") as e:
            s.step_batch_uniforms(states, np.array([0, 1]), u)
        assert "\n" not in str(e.value)
    with pytest.raises(SimulatorError, match=r"actions \(2,\)"):
        s.step_batch_uniforms(states, np.array([0, 1, 2]), np.zeros((2, 2)))
    with pytest.raises(SimulatorError, match="noise"):
        sims.make(task, noise=1.5)


def test_an_unknown_task_is_one_error_line():
    with pytest.raises(SimulatorError, match="unknown task 'grid'; choose one of nav"):
        sims.make("grid")
