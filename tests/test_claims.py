"""The claims' statistics and rules (refdop.reproduce.paired, claims, judge) on hand-made
numbers: the t distribution against known values, the exact Wilcoxon test against its
definition, Holm's correction and TOST by hand, and each verdict rule on data built to
trigger it. Hand-made noise draws from seed 200 (the tests' seeds start at 200)."""

import itertools
import math
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from refdop import algorithms, statistics
from refdop.reproduce import claims, judge, paired
from refdop.reproduce.claims import Claim
from refdop.reproduce.stats import Series

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER = os.path.join(os.path.dirname(ROOT), "shared", "paper", "dop_aamas18.tex")
NOISE = np.random.default_rng(200).normal(size=(6, 10))  # six fixed noise patterns


def fake(algo, task="nav", **cols):
    """A Series from columns given as [seeds] (one iteration) or [seeds, iterations]."""
    arrays = {k: np.asarray(v, float) for k, v in cols.items()}
    arrays = {k: v.reshape(-1, 1) if v.ndim == 1 else v for k, v in arrays.items()}
    shape = next(iter(arrays.values())).shape
    data = {c: arrays.get(c, np.full(shape, np.nan)) for c in
            ("reward", "policy", "success", "states", "new", "generated", "floor",
             "planner_states", "planner_sim_calls", "samples")}
    return Series(task, algo, tuple(range(shape[0])), data, np.zeros(shape[0]))


def one(*parts, task="nav"):
    return (Claim("test", task, "Sec. 0", "a test claim", "words", tuple(parts)),)


def verdict_of(parts, runs, task="nav"):
    j = judge.judge_all({task: runs}, one(*parts, task=task))
    (c,) = j.claims
    return c.verdict, [r.status for r in c.parts]


# --- the distributions ---------------------------------------------------------------------
def test_t_cdf_matches_closed_forms_and_tables():
    for t in (-7.0, -1.0, -0.3, 0.0, 0.4, 1.0, 2.5, 40.0):
        assert paired.t_cdf(t, 1) == pytest.approx(0.5 + math.atan(t) / math.pi, abs=1e-13)
        assert paired.t_cdf(t, 2) == pytest.approx(0.5 + t / (2 * math.sqrt(2 + t * t)),
                                                   abs=1e-13)
    # Student's table: two-sided 5% and 10% critical values
    assert paired.t_ppf(0.975, 9) == pytest.approx(2.262157, abs=1e-6)
    assert paired.t_ppf(0.95, 9) == pytest.approx(1.833113, abs=1e-6)
    assert paired.t_ppf(0.975, 1) == pytest.approx(12.706205, abs=1e-6)
    assert paired.t_ppf(0.995, 4) == pytest.approx(4.604095, abs=1e-6)
    # a large df is close to the normal distribution (within about 1.4e-6 at df = 1e5)
    assert paired.t_cdf(1.96, 1e5) == pytest.approx(0.5 * (1 + math.erf(1.96 / math.sqrt(2))),
                                                    abs=1e-5)
    assert paired.t_cdf(math.inf, 3) == 1.0 and paired.t_cdf(-math.inf, 3) == 0.0


def test_incomplete_beta_identities():
    for x in (0.0, 0.1, 0.5, 0.93, 1.0):
        assert statistics.betainc(1.0, 1.0, x) == pytest.approx(x, abs=1e-14)
        assert statistics.betainc(3.0, 1.0, x) == pytest.approx(x ** 3, abs=1e-14)
        assert statistics.betainc(2.5, 4.0, x) + statistics.betainc(4.0, 2.5, 1 - x) == \
            pytest.approx(1.0, abs=1e-13)


def test_against_scipy():
    ss = pytest.importorskip("scipy.stats")
    for df in (1, 2, 4, 9, 30, 300):
        for t in np.linspace(-12, 12, 49):
            assert paired.t_cdf(t, df) == pytest.approx(ss.t.cdf(t, df), abs=1e-9)
        for q in (0.001, 0.05, 0.5, 0.975, 0.9995):
            assert paired.t_ppf(q, df) == pytest.approx(ss.t.ppf(q, df), rel=1e-9, abs=1e-9)
    for row in NOISE:
        x = row[:8] + 0.4
        for alt in paired.ALTERNATIVES:
            assert paired.t_test(x, 0.1, alt) == pytest.approx(
                ss.ttest_1samp(x, 0.1, alternative=alt).pvalue, abs=1e-12)
            assert paired.wilcoxon(x, 0.0, alt) == pytest.approx(
                ss.wilcoxon(x, alternative=alt, method="exact").pvalue, abs=1e-12)


def test_t_test_by_hand():
    x = [1.0, 2.0, 3.0, 4.0, 5.0]  # mean 3, s = sqrt(2.5)
    t = (3 - 1) / (math.sqrt(2.5) / math.sqrt(5))
    assert paired.t_test(x, 1.0, "greater") == pytest.approx(1 - paired.t_cdf(t, 4))
    assert paired.t_test(x, 1.0, "less") == pytest.approx(paired.t_cdf(t, 4))
    assert paired.t_test([2.0] * 4, 1.0, "greater") == 0.0  # no spread: decided by the mean
    assert paired.t_test([2.0] * 4, 1.0, "less") == 1.0
    assert paired.t_test([1.0] * 4, 1.0, "greater") == 0.5
    assert paired.t_test([5.0], 0.0, "greater") == 1.0  # one value shows nothing
    e = paired.effect(x, 1.0)
    assert (e.n, e.mean, e.sd) == (5, 3.0, pytest.approx(math.sqrt(2.5)))
    half = paired.t_ppf(0.975, 4) * math.sqrt(2.5 / 5)
    assert (e.low, e.high) == (pytest.approx(3 - half), pytest.approx(3 + half))
    assert e.d_z == pytest.approx(2 / math.sqrt(2.5))


@given(st.lists(st.integers(-4, 4), min_size=1, max_size=8))
def test_wilcoxon_is_its_definition(values):
    """The exact p equals the share of the 2^n sign patterns of the (mid)ranks whose
    positive-rank sum is at least the observed one."""
    d = np.array([v for v in values if v != 0], float)
    if len(d) == 0:
        assert paired.wilcoxon(values) == 1.0
        return
    a = np.abs(d)
    ranks = np.array([np.sum(a < v) + (np.sum(a == v) + 1) / 2 for v in a])
    observed = ranks[d > 0].sum()
    patterns = [sum(r for r, s in zip(ranks, signs, strict=True) if s)
                for signs in itertools.product((0, 1), repeat=len(d))]
    expect = np.mean([w >= observed - 1e-9 for w in patterns])
    assert paired.wilcoxon(values, 0.0, "greater") == pytest.approx(expect)


def test_holm_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04 -> monotone 0.06
    adj = paired.holm([0.01, 0.04, 0.03, 0.005])
    assert adj == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert list(adj <= 0.05) == [True, False, False, True]
    assert paired.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


@given(st.lists(st.floats(0, 1), min_size=1, max_size=12), st.floats(0.001, 0.2))
def test_holm_rejects_as_the_step_down_rule(p, alpha):
    order = sorted(range(len(p)), key=lambda i: p[i])
    reject = [False] * len(p)
    for k, i in enumerate(order):
        if p[i] > alpha / (len(p) - k):
            break
        reject[i] = True
    assert list(paired.holm(p) <= alpha) == reject
    assert all(a >= b for a, b in zip(paired.holm(p), p, strict=True))


def test_tost_on_hand_made_data():
    tight = 0.2 + 0.1 * NOISE[0]  # close to 0.2, well inside +-1
    assert paired.tost(tight, -1, 1) < 1e-6 and paired.outside(tight, -1, 1) > 0.99
    wide = 0.9 + 2.0 * NOISE[1]  # mean near the edge, spread too wide to show anything
    assert paired.tost(wide, -1, 1) > 0.3 and paired.outside(wide, -1, 1) > 0.3
    beyond = 1.8 + 0.1 * NOISE[2]  # clearly outside
    assert paired.tost(beyond, -1, 1) > 0.99 and paired.outside(beyond, -1, 1) < 1e-6
    # TOST's p is the larger one-sided p
    assert paired.tost(wide, -1, 1) == max(paired.t_test(wide, -1, "greater"),
                                           paired.t_test(wide, 1, "less"))


# --- the rules, on data built to trigger each ----------------------------------------------
def _pair(dop_reward, van_reward, dop_states, van_states):
    return {"dop": fake("dop", reward=dop_reward, states=dop_states),
            "vanilla-uct": fake("vanilla-uct", reward=van_reward, states=van_states)}


BASE = 15 + NOISE[3]
STATES = 1000 * np.exp(0.05 * NOISE[4])


def test_a_clear_win_reproduces():
    runs = _pair(BASE + 2 + 0.3 * NOISE[5], BASE, 0.5 * STATES, STATES)
    parts = (claims.higher("dop", "vanilla-uct"), claims.fewer_states("dop", "vanilla-uct"),
             claims.about("dop", "vanilla-uct", 0.5))
    assert verdict_of(parts, runs) == ("reproduced", ["holds", "holds", "holds"])


def test_a_noise_level_difference_is_not_shown():
    runs = _pair(BASE + 0.1 + NOISE[5], BASE, 0.5 * STATES, STATES)
    v, status = verdict_of((claims.higher("dop", "vanilla-uct"),
                            claims.fewer_states("dop", "vanilla-uct")), runs)
    assert v == "not reproduced" and status == ["not shown", "holds"]


def test_a_significant_reversal_is_a_contradiction():
    runs = _pair(BASE - 2 + 0.3 * NOISE[5], BASE, 0.5 * STATES, STATES)
    v, status = verdict_of((claims.higher("dop", "vanilla-uct"),
                            claims.fewer_states("dop", "vanilla-uct")), runs)
    assert v == "not reproduced" and status == ["contradicted", "holds"]
    # a contradicted part that is not core sinks the claim all the same
    runs = _pair(BASE, BASE, 0.9 * STATES, STATES)  # 10% fewer, not ~50%
    v, status = verdict_of((claims.fewer_states("dop", "vanilla-uct"),
                            claims.about("dop", "vanilla-uct", 0.5)), runs)
    assert v == "not reproduced" and status == ["holds", "contradicted"]


def test_partly_only_when_the_core_holds_and_nothing_is_contradicted():
    # clearly fewer states; the saving sits at the edge of 45 +- 15% (60%), with spread
    runs = _pair(BASE, BASE, STATES * (0.4 - 0.1 * NOISE[5]), STATES)
    parts = (claims.fewer_states("dop", "vanilla-uct"), claims.about("dop", "vanilla-uct", 0.45))
    assert verdict_of(parts, runs) == ("partly", ["holds", "not shown"])
    # the same numbers with the magnitude made core: not reproduced
    core = (parts[0], claims.about("dop", "vanilla-uct", 0.45, core=True))
    assert verdict_of(core, runs)[0] == "not reproduced"
    # a core part not shown is never partly, whatever holds beside it
    runs = _pair(BASE + 0.1 + NOISE[5], BASE, 0.5 * STATES, STATES)
    parts = (claims.higher("dop", "vanilla-uct"),
             claims.fewer_states("dop", "vanilla-uct", core=False))
    assert verdict_of(parts, runs) == ("not reproduced", ["not shown", "holds"])


def test_comparable_is_an_equivalence_test():
    close = _pair(BASE + 0.2 + 0.1 * NOISE[5], BASE, STATES, STATES)
    assert verdict_of((claims.comparable("dop", "vanilla-uct"),), close)[1] == ["holds"]
    far = _pair(BASE + 3 + 0.1 * NOISE[5], BASE, STATES, STATES)
    assert verdict_of((claims.comparable("dop", "vanilla-uct"),), far)[1] == ["contradicted"]
    wide = _pair(BASE + 3 * NOISE[5], BASE, STATES, STATES)  # no difference, no precision
    assert verdict_of((claims.comparable("dop", "vanilla-uct"),), wide)[1] == ["not shown"]


def test_holm_runs_over_every_part_together():
    """A part that holds alone fails among many: the family's size matters."""
    runs = _pair(BASE + 1.2 + NOISE[5], BASE, STATES, STATES)
    part = claims.higher("dop", "vanilla-uct")
    alone = judge.judge_all({"nav": runs}, one(part))
    p = alone.claims[0].parts[0].p
    assert alone.family == 1 and alone.claims[0].parts[0].status == "holds" and p < 0.05
    k = int(claims.ALPHA / p) + 1  # enough copies that Holm's first threshold is below p
    crowd = judge.judge_all({"nav": runs}, one(*[part] * k))
    r = crowd.claims[0].parts[0]
    assert crowd.family == k and r.status == "not shown"
    assert r.p_holm == pytest.approx(min(1.0, k * r.p))


def test_against_every_other_algorithm_holds_only_against_each():
    runs = {"random-uct": fake("random-uct", states=0.3 * STATES),
            "dop": fake("dop", states=0.6 * STATES), "qcp": fake("qcp", states=STATES)}
    part = claims.fewer_states("random-uct", claims.ALL)
    claim = one(part)
    j = judge.judge_all({"nav": runs}, claim)
    assert j.claims[0].verdict == "not tested"  # the other paper algorithms did not run
    for a in algorithms.paper_algos("nav"):
        runs.setdefault(a, fake(a, states=2 * STATES))
    r = judge.judge_all({"nav": runs}, claim).claims[0].parts[0]
    assert r.status == "holds" and r.vs == "dop"  # the closest is the one shown
    runs["qcp"] = fake("qcp", states=0.1 * STATES)
    assert judge.judge_all({"nav": runs}, claim).claims[0].parts[0].status == "contradicted"


def test_per_seed_statistics():
    a = fake("dop", reward=[[1.0, 3.0], [2.0, 2.5]], policy=[[1, 2], [1, 4]],
             floor=[[0.5, 0.5], [3, 3]], states=[[50, 100], [40, 80]])
    b = fake("vanilla-uct", reward=[[1.0, 1.0], [1.0, 2.0]], states=[[100, 200], [100, 100]])
    x = {m: judge.per_seed(claims.Part("x", "", "dop", "vanilla-uct", m, col=c), a, b)
         for m, c in (("diff", "reward"), ("log-ratio", "states"), ("saving", "states"),
                      ("excess", "states"))}
    assert x["diff"] == {0: 2.0, 1: 0.5}
    assert x["log-ratio"] == pytest.approx({0: math.log(0.5), 1: math.log(0.8)})
    assert x["saving"] == pytest.approx({0: 0.5, 1: 0.2})
    assert x["excess"] == pytest.approx({0: -0.5, 1: -0.2})
    assert judge.per_seed(claims.improves("dop"), a, None) == {0: 2.0, 1: 0.5}
    assert judge.per_seed(claims.effective("dop"), a, None) == {0: 1.5, 1: 1.0}
    first = claims.Part("x", "", "dop", "vanilla-uct", when="first")
    assert judge.per_seed(first, a, b) == {0: 1.0, 1: 0.75}  # iterations 1-2 of 2


def test_pairs_are_the_seeds_both_ran():
    a = fake("dop", reward=[1, 2, 3, 4, 5.0])
    b = Series("nav", "vanilla-uct", (3, 4, 5), {**a.data, "reward": np.array([[0.0]] * 3)},
               np.zeros(3))
    assert judge.per_seed(claims.higher("dop", "vanilla-uct"), a, b) == {3: 4.0, 4: 5.0}


def test_untestable_and_not_tested():
    j = judge.judge_all({"handover": {}}, tuple(c for c in claims.CLAIMS
                                                if c.key == "handover-real"))
    assert j.claims[0].verdict == "untestable here" and "NAO" in j.claims[0].why
    only_dop = {"dop": fake("dop", reward=BASE)}
    c = next(c for c in claims.CLAIMS if c.key == "nav-qcp")
    v = judge.judge_all({"nav": only_dop}, (c,)).claims[0]
    assert v.verdict == "not tested" and algorithms.label("qcp") in v.why
    one_seed = {"dop": fake("dop", reward=[1.0]), "qcp": fake("qcp", reward=[0.0])}
    assert judge.judge_all({"nav": one_seed}, (c,)).claims[0].verdict == "not tested"


# --- the claims themselves ------------------------------------------------------------------
def test_only_paper_algorithms_are_subjects():
    algorithms.register(algorithms.AlgoSpec("ref-planner", "Ref", "#000000", rule="all",
                                            learner="refdop.algorithms.uct:TreeLearner",
                                            role="reference"))
    try:
        for c in claims.CLAIMS:
            paper = set(algorithms.paper_algos(c.task))
            for p in claims.parts_of(c):
                others = [p.b] if isinstance(p.b, str) else list(p.b)
                assert {x for x in [p.a, *others] if x} <= paper, (c.key, p)
    finally:
        algorithms.unregister("ref-planner")


def test_every_claim_the_review_names_is_covered():
    keys = {c.key for c in claims.CLAIMS}
    assert {"nav-vanilla", "nav-qcp", "nav-random", "nav-competitive", "nav-complete",
            "fetch-outperform", "fetch-vanilla", "handover-vanilla", "handover-qcp",
            "handover-real"} <= keys
    assert {f"{t}-learning" for t in algorithms.TASKS} <= keys
    fetch = next(c for c in claims.CLAIMS if c.key == "fetch-outperform")
    against = {p.b for p in claims.parts_of(fetch) if p.name == "reward"}
    assert against == set(algorithms.paper_algos("fetch")) - {"dop"}  # every other one
    handover = next(c for c in claims.CLAIMS if c.key == "handover-vanilla")
    assert {p.name for p in handover.parts} >= {"reward", "states", "policy"}


@pytest.mark.skipif(not os.path.exists(PAPER), reason="the paper's source is not beside the repo")
def test_the_claims_quote_full_sentences_verbatim():
    tex = " ".join(open(PAPER, encoding="utf-8").read().split())
    for c in claims.CLAIMS:
        words = " ".join(c.words.split())
        at = tex.find(words)
        assert at >= 0, c.words[:60]
        before = tex[:at].rstrip()
        assert before.endswith((".", "}", ":")) or before.endswith("\\maketitle"), c.key
        assert words.endswith("."), c.key  # a whole sentence, not a clause
        assert "\\" not in claims.detex(c.words) and "$" not in claims.detex(c.words)
