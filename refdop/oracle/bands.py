"""Statistical bands for what exact vectors cannot pin: whole runs and the simulators' chance.

`write_bands` runs `algo` on `task` for `seeds` seeds through the public harness
(refdop.experiment.harness.run_algorithm) and writes, per iteration, the mean, standard
deviation and 95% confidence interval of each metric in METRICS, with every seed's
values; and, for the simulator, samples and exact probabilities of two chance parts:

    reset   Delta: each state coordinate's marginal law, and the support (the set of
            states reset may return), from the simulator's documented rule
    noise   the next state of one fixed (state, action) pair: with probability
            1 - noise the intended outcome, else the outcome of a uniform action

`check_bands` compares another implementation's results against a bands directory:

    metrics  Welch's two-sample t-test of equal means per (metric, iteration), with
             Holm's correction over all of them at family level ALPHA
    reset    every sample in the support; Pearson's chi-square per coordinate, Holm
    noise    Pearson's chi-square over the outcomes (their keys)

File formats: docs/oracle.md, "Bands".
"""

from __future__ import annotations

import itertools

import numpy as np

import refdop
from refdop import config as cfg
from refdop.experiment.harness import make_sim
from refdop.oracle import files, stats
from refdop.oracle.files import OracleError
from refdop.oracle.schema import SCHEMA

METRICS = ("reward", "states_explored")
ALPHA = 0.001  # family-wise false-alarm rate of each of the three checks (metrics, reset, noise)
BANDS = "bands.json"
BANDS_VERSION = 1  # the bands' format (bands.json), versioned apart from the manifests
NOISE_PAIR = {"nav": ([0, 5, 10, 15, 12, 3], 3 + 5 * 3 + 25 * 3),  # all robots right
              "fetch": ([8, 9, 5, 4, 4], 0),  # arm-up; every action moves elsewhere
              "handover": (None, 1)}  # body-forward from a fixed reset state


# --- the simulator's chance parts ---------------------------------------------------------------
def reset_support(sim) -> tuple[np.ndarray | None, list[tuple[np.ndarray, np.ndarray]]]:
    """(the support's keys, sorted, or None when it is a product of ranges; the marginal
    (values, probabilities) of every state coordinate) of Delta."""
    if sim.name == "nav":
        g = sim.targets.tolist()
        rows = [(*p, *g) for p in itertools.permutations(range(16), 3) if list(p) != g]
        states = np.array(rows, np.int64)
    elif sim.name == "fetch":
        states = sim.start_poses()
    else:
        from sims.handover import DIMS, START_FIXED, START_RANGES
        fixed = dict(START_FIXED)
        ranges = {i: (lo, hi) for i, lo, hi in START_RANGES}
        marg = []
        for i in range(len(DIMS)):
            lo, hi = ranges.get(i, (fixed.get(i, 0), fixed.get(i, 0) + 1))
            marg.append((np.arange(lo, hi), np.full(hi - lo, 1.0 / (hi - lo))))
        return None, marg
    marg = []
    for j in range(states.shape[1]):
        values, counts = np.unique(states[:, j], return_counts=True)
        marg.append((values, counts / len(states)))
    return np.sort(sim.keys(states)), marg


def in_support(sim, states: np.ndarray, keys, marginals) -> np.ndarray:
    """bool [N]: each state is one that reset may return."""
    if keys is not None:
        k = sim.keys(states)
        at = np.minimum(np.searchsorted(keys, k), len(keys) - 1)
        return keys[at] == k
    return np.all([np.isin(states[:, j], v) for j, (v, _) in enumerate(marginals)], axis=0)


def noise_outcomes(sim, state, action: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(intended next key, outcome keys [k], their probabilities [k]) of one step."""
    A = sim.n_actions
    acts = np.arange(A)
    nxt, _, _ = sim.step_batch_uniforms(np.repeat(np.asarray(state)[None], A, 0), acts,
                                        np.tile([1.0, 0.0], (A, 1)))  # u0 = 1: never noisy
    keys = sim.keys(nxt)
    outcome, mult = np.unique(keys, return_counts=True)
    intended = int(keys[action])
    probs = sim.noise * mult / A + (1.0 - sim.noise) * (outcome == intended)
    return intended, outcome, probs


def _noise_pair(sim):
    state, action = NOISE_PAIR[sim.name]
    if state is None:
        state = sim.reset(np.random.default_rng(0)).tolist()
    return np.asarray(state, np.int64), action


# --- writing ------------------------------------------------------------------------------------
def run_metrics(task: str, algo: str, seeds: list[int], config: cfg.Config) -> dict:
    """{metric: float64 [len(seeds), iterations]} of whole runs, through the harness."""
    from refdop.experiment.harness import run_algorithm

    sim = make_sim(task, config)
    out = {m: [] for m in METRICS}
    for seed in seeds:
        recs = run_algorithm(sim, config, seed, algo).records
        for m in METRICS:
            out[m].append([float(r.metrics[m]) for r in recs])
    return {m: np.array(v, np.float64) for m, v in out.items()}


def _summary(x: np.ndarray) -> dict:
    cols = [stats.mean_ci(x[:, k]) for k in range(x.shape[1])]
    return {"per_seed": x.tolist(), "mean": [c[0] for c in cols], "std": [c[1] for c in cols],
            "ci95_low": [c[2] for c in cols], "ci95_high": [c[3] for c in cols]}


def write_bands(out, task: str, algo: str, n_seeds: int, overrides: list[str],
                samples: int, first_seed: int = 0) -> dict:
    """Run the seeds, sample the simulator, write DIR/bands.json and its two .npy files
    (whole or not at all; `out` is checked before anything runs)."""
    if n_seeds < 2 or samples < 1:
        raise OracleError(f"bands need --seeds >= 2 and --samples >= 1, got {n_seeds}, {samples}")
    files.check_target(out, BANDS, "bands")
    config = cfg.with_overrides(cfg.preset(task), overrides)
    seeds = list(range(first_seed, first_seed + n_seeds))
    metrics = run_metrics(task, algo, seeds, config)
    sim = make_sim(task, config)
    rng = np.random.default_rng(np.random.SeedSequence([first_seed, 7]))
    resets = np.array([sim.reset(rng) for _ in range(samples)], np.int64)
    state, action = _noise_pair(sim)
    nxt, _, _ = sim.step_batch(np.repeat(state[None], samples, 0),
                               np.full(samples, action), rng)
    keys, marg = reset_support(sim)
    intended, outcome, probs = noise_outcomes(sim, state, action)
    doc = {
        "schema": SCHEMA, "schema_version": BANDS_VERSION, "kind": "bands",
        "refdop_version": refdop.__version__,
        "command": f"python -m refdop.oracle bands --task {task} --algo {algo} --seeds {n_seeds}"
                   + "".join(f" --set {o}" for o in overrides) + f" --samples {samples}"
                   + (f" --first-seed {first_seed}" if first_seed else ""),
        "task": task, "algo": algo, "seeds": seeds, "config": cfg.to_dict(config),
        "alpha": ALPHA, "tests": {
            "metrics": "Welch two-sample t-test per (metric, iteration), Holm-corrected",
            "reset": "every sample in the support; chi-square per coordinate, Holm-corrected",
            "noise": "chi-square over the outcome keys"},
        "metrics": {m: _summary(v) for m, v in metrics.items()},
        "reset": {"samples": "reset_states.npy", "support_size": None if keys is None
                  else len(keys), "marginals": [{"index": j, "values": v.tolist(),
                                                 "probs": p.tolist()}
                                                for j, (v, p) in enumerate(marg)]},
        "noise": {"state": state.tolist(), "action": action, "noise": sim.noise,
                  "samples": "noise_next_states.npy", "intended_key": intended,
                  "keys": outcome.tolist(), "probs": probs.tolist()},
    }
    with files.Staged(out, BANDS, "bands") as staged:
        staged.save_npy("reset_states.npy", resets)
        staged.save_npy("noise_next_states.npy", nxt)
        staged.write_text(BANDS, files.dumps(doc))
        staged.commit()
    return doc


# --- checking -----------------------------------------------------------------------------------
def _read(root, kinds: tuple[str, ...]) -> dict:
    path = files.inside(root, BANDS, "bands file")
    if not path.exists():
        raise OracleError(f"{path}: no such file (expected a bands directory)")
    doc = files.read_json(path, "bands file")
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise OracleError(f"{path}: schema must be {SCHEMA!r}")
    if doc.get("schema_version") != BANDS_VERSION:
        raise OracleError(f"{path}: schema_version must be {BANDS_VERSION}, got "
                          f"{doc.get('schema_version')!r}")
    if doc.get("kind") not in kinds:
        raise OracleError(f"{path}: kind must be {' or '.join(kinds)}, got {doc.get('kind')!r}")
    return doc


def _per_seed(doc: dict, m: str, where) -> np.ndarray:
    v = doc.get("metrics", {}).get(m)
    v = v.get("per_seed") if isinstance(v, dict) else v
    try:
        a = np.array(v, np.float64)
    except (TypeError, ValueError):
        a = np.empty(0)
    if a.ndim != 2 or a.shape[0] < 2:
        raise OracleError(f"{where}: metrics.{m} must be [seeds >= 2][iterations] numbers")
    return a


def _samples(root, doc: dict, part: str, d: int) -> np.ndarray | None:
    name = doc[part].get("samples") if isinstance(doc.get(part), dict) else None
    if name is None:
        return None
    path = files.inside(root, name, f"{part} samples")
    h = files.npy_header(path, f"{part} samples")
    if len(h.shape) != 2 or h.shape[1] != d or h.dtype.kind not in "iu":
        raise OracleError(f"{path}: {part} samples must be int [N, {d}], got {h.dtype} "
                          f"{list(h.shape)}")
    return files.npy_data(h).astype(np.int64)


def check_bands(bands_dir, results_dir) -> tuple[bool, str]:
    """(all pass, the report) of `results_dir` against `bands_dir` (module docstring)."""
    ref = _read(bands_dir, ("bands",))
    got = _read(results_dir, ("bands", "bands-results"))
    if (got.get("task"), got.get("algo")) != (ref["task"], ref["algo"]):
        raise OracleError(f"results are for {got.get('task')}/{got.get('algo')}, the bands "
                          f"for {ref['task']}/{ref['algo']}")
    rows = []  # (name, ok, detail)
    tests = []
    for m in METRICS:
        a, b = _per_seed(ref, m, bands_dir), _per_seed(got, m, results_dir)
        if a.shape[1] != b.shape[1]:
            rows.append((m, False, f"{b.shape[1]} iterations, the bands have {a.shape[1]}"))
            continue
        for k in range(a.shape[1]):
            t, _, p = stats.welch(b[:, k], a[:, k])
            ra, rb = stats.mean_ci(a[:, k]), stats.mean_ci(b[:, k])
            tests.append((f"{m}[{k + 1}]", p, f"bands {ra[0]:.4g} [{ra[2]:.4g}, {ra[3]:.4g}]  "
                          f"results {rb[0]:.4g} [{rb[2]:.4g}, {rb[3]:.4g}]  t {t:.3g}"))
    rows += _holm(tests)
    sim = make_sim(ref["task"], cfg.from_dict(ref["config"]))
    d = sim.state_shape[0]
    resets = _samples(results_dir, got, "reset", d)
    if resets is None:
        rows.append(("reset", True, "skipped: no reset samples in the results"))
    else:
        rows += _check_reset(sim, resets)
    nexts = _samples(results_dir, got, "noise", d)
    if nexts is None:
        rows.append(("noise", True, "skipped: no noise samples in the results"))
    else:
        rows.append(_check_noise(sim, ref["noise"], nexts))
    ok = all(r[1] for r in rows)
    width = max(len(r[0]) for r in rows)
    lines = [f"{'check':<{width}}  status  detail"]
    lines += [f"{n:<{width}}  {'PASS' if o else 'FAIL':<6}  {t}" for n, o, t in rows]
    lines.append(f"{sum(r[1] for r in rows)}/{len(rows)} checks pass (family alpha {ALPHA})")
    return ok, "\n".join(lines)


def _holm(tests: list[tuple[str, float, str]]) -> list[tuple[str, bool, str]]:
    reject = stats.holm([p for _, p, _ in tests], ALPHA)
    return [(n, not r, f"{t}  p {p:.3g}") for (n, p, t), r in zip(tests, reject, strict=True)]


def _check_reset(sim, resets: np.ndarray) -> list[tuple[str, bool, str]]:
    keys, marg = reset_support(sim)
    inside = in_support(sim, resets, keys, marg)
    rows = [("reset support", bool(inside.all()),
             f"{int((~inside).sum())} of {len(resets)} samples outside Delta's support")]
    tests, fixed = [], {}
    for j, (values, probs) in enumerate(marg):
        if len(values) < 2:  # a constant coordinate: no test, every sample must have it
            same = bool(np.all(resets[:, j] == values[0]))
            fixed[j] = (f"reset coordinate {j}", same, f"always {values[0]}" if same
                        else f"must always be {values[0]}")
            continue
        counts = np.array([(resets[:, j] == v).sum() for v in values])
        outside = len(resets) - counts.sum()
        stat, dof, p = stats.chi2_gof(np.append(counts, outside), np.append(probs, 0.0))
        tests.append((f"reset coordinate {j}", p, f"chi2 {stat:.4g} dof {dof}"))
    tested = iter(_holm(tests))
    return rows + [fixed[j] if j in fixed else next(tested) for j in range(len(marg))]


def _check_noise(sim, ref: dict, nexts: np.ndarray) -> tuple[str, bool, str]:
    keys = np.array(ref["keys"], np.int64)
    probs = np.array(ref["probs"])
    got = sim.keys(nexts)
    counts = np.array([(got == k).sum() for k in keys])
    stat, dof, p = stats.chi2_gof(np.append(counts, len(got) - counts.sum()),
                                  np.append(probs, 0.0))
    # the noise rate implied by the share of unintended outcomes
    p_same = probs[keys == ref["intended_key"]][0]
    share = 1.0 - (got == ref["intended_key"]).mean()
    rate = share / (1.0 - (p_same - (1.0 - ref["noise"])) / ref["noise"]) if ref["noise"] \
        else share
    return ("noise outcomes", p > ALPHA, f"chi2 {stat:.4g} dof {dof}  p {p:.3g}  "
            f"implied noise rate {rate:.4f} (bands {ref['noise']})")
