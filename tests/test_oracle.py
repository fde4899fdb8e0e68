"""The oracle: export is reproducible, refdop passes its own check, the checker catches
perturbations and bad files, and the committed vectors match a fresh export."""

from __future__ import annotations

import json
import pathlib
import shutil

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import sims
from refdop.nn import qnet
from refdop.oracle import __main__ as cli
from refdop.oracle import cases_sim, files, suite
from refdop.oracle.check import check, compare_field
from refdop.oracle.export import build_cases, export, run

ROOT = pathlib.Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "tests" / "oracle"
REGENERATE = "python -m refdop.oracle export tests/oracle"


def _files(d: pathlib.Path) -> dict[str, bytes]:
    """Every file of a suite but provenance.json, which records where it came from."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != suite.PROVENANCE}


def _manifest(d: pathlib.Path) -> dict:
    return json.loads((d / suite.MANIFEST).read_text())


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> pathlib.Path:
    d = tmp_path_factory.mktemp("vectors")
    export(d)
    return d


@pytest.fixture(scope="module")
def own_results(fresh, tmp_path_factory) -> pathlib.Path:
    d = tmp_path_factory.mktemp("results")
    run(fresh, d)
    return d


@pytest.mark.benchmark
def test_export_twice_is_byte_identical(fresh, tmp_path):
    export(tmp_path)
    assert _files(tmp_path) == _files(fresh)
    prov = json.loads((tmp_path / suite.PROVENANCE).read_text())
    assert set(prov) == {"git_commit", "git_dirty", "dirty_paths", "python", "versions", "suite"}


def _masked(m: dict) -> dict:
    """A manifest without what may differ between machines: the digest, and the hashes of
    outputs that pass through BLAS or libm (`bitwise: false`)."""
    m = json.loads(json.dumps(m))
    m.pop("digest")
    for c in m["cases"]:
        for ref in c["outputs"].values():
            if not ref["bitwise"]:
                ref.pop("sha256")
    return m


def test_committed_vectors_match_a_fresh_export(fresh):
    """Inputs and bitwise outputs byte for byte; outputs that pass through BLAS or libm
    within their own tolerance (another CPU may round them differently)."""
    want, got = _masked(_manifest(COMMITTED)), _masked(_manifest(fresh))
    w_cases, g_cases = {c["name"]: c for c in want["cases"]}, {c["name"]: c for c in got["cases"]}
    changed = sorted(n for n in w_cases.keys() | g_cases.keys()
                     if w_cases.get(n) != g_cases.get(n))
    assert not changed and want == got, (f"tests/oracle's manifest differs from a fresh export "
                                         f"in {changed[:3]}; if intended, run {REGENERATE}")
    committed_files = set(_files(COMMITTED))
    listed = {suite.MANIFEST}
    for c in _manifest(fresh)["cases"]:
        case = suite.load_case(COMMITTED, next(e for e in _manifest(COMMITTED)["cases"]
                                              if e["name"] == c["name"]))
        for part in ("inputs", "outputs"):
            for f, ref in c[part].items():
                listed.add(ref["file"])
                a, b = (d / ref["file"] for d in (fresh, COMMITTED))
                if part == "inputs" or ref["bitwise"]:
                    assert a.read_bytes() == b.read_bytes(), (c["name"], f, REGENERATE)
                else:
                    r = compare_field(f, np.load(a), case.outputs[f], ref["tolerance"])
                    assert r.ok, (c["name"], f, r.note, REGENERATE)
    assert committed_files == listed, sorted(committed_files ^ listed)[:3]


def test_the_provenance_of_the_committed_vectors_is_right():
    prov = json.loads((COMMITTED / suite.PROVENANCE).read_text())
    got = _files(COMMITTED)
    assert prov["suite"] == {"files": len(got), "bytes": sum(len(b) for b in got.values())}
    assert prov["suite"]["bytes"] < 5_000_000
    assert isinstance(prov["git_dirty"], bool) and len(prov["git_commit"]) == 40


def test_manifest_records_how_it_was_made(fresh):
    m = _manifest(fresh)
    assert m["schema"] == suite.SCHEMA and m["schema_version"] == suite.SCHEMA_VERSION == 2
    assert m["command"] == "python -m refdop.oracle export DIR" and m["config"]["seed"] == 0
    assert m["digest"] == suite.digest(m)
    for c in m["cases"]:
        assert c["name"].startswith(c["stage"] + ".") and c["doc"]
        assert c["precision"] == ("float32" if c["name"].endswith("nav32") else "float64")
        for ref in c["outputs"].values():
            assert ref["tolerance"]["kind"] in ("exact", "close")
            assert ref["bitwise"] or ref["tolerance"]["kind"] == "close"


def test_refdop_passes_its_own_check(fresh, own_results, capsys):
    assert cli.main(["check", str(fresh), "--results", str(own_results)]) == 0
    out = capsys.readouterr().out
    n = len(_manifest(fresh)["cases"])
    assert f"{n}/{n} cases pass" in out and "FAIL" not in out


def test_run_reproduces_every_output_from_the_stored_inputs(fresh, own_results):
    """`run` on the stored files gives export's outputs bit for bit: nothing is hidden."""
    for c in _manifest(fresh)["cases"]:
        for f, ref in c["outputs"].items():
            assert (own_results / ref["file"]).read_bytes() == (fresh / ref["file"]).read_bytes(), \
                (c["name"], f)
    names = [c.name for c in build_cases(0)]
    assert [c["name"] for c in _manifest(own_results)["cases"]] == names


def _perturbed(src: pathlib.Path, dst: pathlib.Path, case: str, field: str, fn) -> None:
    shutil.copytree(src, dst)
    path = dst / case / "outputs" / f"{field}.npy"
    np.save(path, fn(np.load(path)))
    m = _manifest(dst)  # refdop's own results record hashes: drop them for an edited file
    for c in m["cases"]:
        for ref in c["outputs"].values():
            ref.pop("sha256", None)
    (dst / suite.MANIFEST).write_text(json.dumps(m))


@pytest.mark.benchmark
@pytest.mark.parametrize("case, field, fn", [
    ("nn.forward.small64", "q", lambda a: a + np.where(np.arange(a.size).reshape(a.shape) == 1,
                                                      1e-6, 0.0)),
    ("sim.nav.swaps", "next_states", lambda a: a + (np.arange(a.size).reshape(a.shape) == 2)),
    ("eq2.offset.boundary", "mask", lambda a: a ^ (np.arange(a.size).reshape(a.shape) == 1)),
])
def test_one_value_beyond_its_tolerance_fails_and_names_its_case(
        fresh, own_results, tmp_path, capsys, case, field, fn):
    _perturbed(own_results, tmp_path / "r", case, field, fn)
    assert cli.main(["check", str(fresh), "--results", str(tmp_path / "r")]) == 1
    out = capsys.readouterr().out
    failing = [ln.split()[0] for ln in out.splitlines() if " FAIL " in ln]
    assert failing == [case]
    assert f"{field}: 1 element(s) differ" in out


def test_a_value_within_its_tolerance_passes(fresh, own_results, tmp_path):
    _perturbed(own_results, tmp_path / "r", "nn.forward.small64", "q", lambda a: a * (1 + 1e-12))
    assert all(r.status == "PASS" for r in check(fresh, tmp_path / "r", ["nn"]))


@pytest.mark.benchmark
def test_missing_case_and_select(fresh, own_results, tmp_path, capsys):
    shutil.copytree(own_results, tmp_path / "r")
    m = _manifest(tmp_path / "r")
    m["cases"] = [c for c in m["cases"] if c["name"] != "td.mask"]
    (tmp_path / "r" / suite.MANIFEST).write_text(json.dumps(m))
    assert cli.main(["check", str(fresh), "--results", str(tmp_path / "r")]) == 1
    assert "td.mask" in capsys.readouterr().out
    assert cli.main(["check", str(fresh), "--results", str(tmp_path / "r"), "--select",
                     "td.absorbing,eq3"]) == 0
    assert [r.name for r in check(fresh, tmp_path / "r", ["td"])] == [
        "td.absorbing", "td.mask", "td.gamma_zero"]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("oracle: error: ") and "Traceback" not in err[0]
    return err[0]


def test_bad_files_exit_2_with_one_line(fresh, own_results, tmp_path, capsys):
    r = tmp_path / "r"
    shutil.copytree(own_results, r)
    manifest = (r / suite.MANIFEST).read_text()
    args = ["check", str(fresh), "--results", str(r)]

    (r / suite.MANIFEST).write_text(manifest[: len(manifest) // 2])  # truncated JSON
    assert cli.main(args) == 2
    assert "not valid JSON" in _one_error_line(capsys)

    (r / suite.MANIFEST).write_text(manifest.replace('"schema_version": 2', '"schema_version": 9'))
    assert cli.main(args) == 2
    assert "schema_version must be 2, got 9" in _one_error_line(capsys)

    (r / suite.MANIFEST).write_text(manifest)
    (r / "adam.clip" / "outputs" / "m.w.npy").unlink()  # a missing file
    assert cli.main(args) == 2
    assert "m.w.npy: no such file" in _one_error_line(capsys)

    assert cli.main(["check", str(tmp_path / "nowhere"), "--results", str(r)]) == 2
    assert "manifest.json: no such file" in _one_error_line(capsys)

    (r / "adam.clip" / "outputs" / "m.w.npy").write_bytes(b"\x93NUMPY garbage")
    assert cli.main(args) == 2
    assert "not a readable .npy file" in _one_error_line(capsys)


def test_a_corrupted_vector_is_refused(fresh, own_results, tmp_path, capsys):
    v = tmp_path / "v"
    shutil.copytree(fresh, v)
    path = v / "td.mask" / "outputs" / "y.npy"
    np.save(path, np.load(path) + 1.0)  # a vector edited by hand, not re-exported
    assert cli.main(["check", str(v), "--results", str(own_results)]) == 2
    assert "sha256 differs" in _one_error_line(capsys)


def test_fetch_steps_start_from_valid_poses_and_read_the_given_table():
    cases = [c for c in cases_sim.fetch_cases(np.random.default_rng(0))
             if c.kind == "sim_step"]
    sim = sims.make("fetch")
    for c in cases:
        assert all(sim.valid[tuple(s[:4])] for s in c.inputs["states"]), c.name
    noise = next(c for c in cases if c.name == "sim.fetch.noise")
    base = cases_sim.compute_step(noise.inputs, noise.params)["next_states"]
    assert len({tuple(s) for s in base}) == 2  # the intended move and the replacement differ
    blocked = dict(noise.inputs, valid=np.zeros_like(noise.inputs["valid"]))
    stay = cases_sim.compute_step(blocked, noise.params)["next_states"]
    assert np.array_equal(stay, noise.inputs["states"])  # every move refused by the input


def test_handover_contacts_off_heading_0_are_far_from_the_bound():
    """docs/spec/handover.md: away from heading 0 the contact test reads libm's cos and sin;
    no case's decision there lies within 1e-9 of dx^2 + dy^2 = m^2, so another libm makes
    the same ones (heading 0 is + - * of exact constants: `sim.handover.touch`)."""
    from sims import handover as H
    from sims import handover_model as model
    sim = sims.make("handover")
    c = sim.jit_kernels()
    m2 = (c.ball_radius + c.hand_radius) ** 2
    near = seen = 0
    for entry in _manifest(COMMITTED)["cases"]:
        if not entry["name"].startswith("sim.handover."):
            continue
        case = suite.load_case(COMMITTED, entry)
        for s, nxt in zip(case.inputs["states"], case.outputs["next_states"], strict=True):
            if s[H.HOLDER]:
                continue
            post = nxt.copy()
            post[H.HOLDER] = 0  # the state the contact test saw
            b = model.ball(c, post)
            for side, (lay, opened) in enumerate(((H.RH, H.R_OPEN), (H.LH, H.L_OPEN))):
                if post[opened] == 0 and post[lay] == post[H.BALL_LEVEL]:
                    p = model.hand(c, post, side)
                    d = (p[0] - b[0]) ** 2 + (p[1] - b[1]) ** 2 - m2
                    seen += 1
                    near += abs(d) < 1e-9
                    assert post[H.HEADING] == 0 or abs(d) > 1e-9, (entry["name"], s)
    assert seen >= 12 and near >= 9  # the touch case's exact touches are at heading 0
    touch = suite.load_case(COMMITTED, next(e for e in _manifest(COMMITTED)["cases"]
                                            if e["name"] == "sim.handover.touch"))
    holder = touch.outputs["next_states"][:, H.HOLDER]
    assert holder[:3].tolist() == [0, 0, 0] and holder[3:6].all()  # equal kept, below taken
    assert holder[6:9].tolist() == [0, 0, 0] and holder[9:].tolist() == [1, 1, 1]
    assert (touch.inputs["states"][9:, [H.R_OPEN, H.L_OPEN]] == 0).all()  # both closed


def test_the_fetch_pose_table_is_far_from_its_thresholds():
    """`valid`, a fetch input, comes from trigonometry and LAPACK: its IK errors stay far
    from IK_TOL, so another machine's rounding cannot flip a pose."""
    from sims import fetch_ik
    sim = sims.make("fetch")
    margin = np.abs(sim.ik_err - fetch_ik.IK_TOL) / fetch_ik.IK_TOL
    assert margin.min() > 0.1


def test_fetch_image_coordinates_are_far_from_rounding_edges():
    """docs/spec/fetch.md, "Images": at S = 32 every rounded arm coordinate of every valid
    pose lies at least 5e-6 px from a half-integer, so the IK solver's last bits (~1e-14
    rad where it converges) cannot move a pixel."""
    sim = sims.make("fetch")
    chain, plane, yaw, pitch, top = sim._pixel_tables(32, rounded=False)
    ok = sim.ik_err <= 1e-3

    def margin(v):
        return float(np.abs(np.abs(v - np.floor(v)) - 0.5).min())

    assert min(margin(chain[ok]), margin(top[ok]), margin(plane), margin(yaw),
               margin(pitch)) > 5e-6
    assert (sim.ik_err > 1e-3).sum() == 78  # the unreachable (ix, iz, ip) of fetch.md
    states = _committed("obs.fetch").inputs["states"]
    assert all(sim.valid[tuple(s[:4])] for s in states)  # images are defined for these only


def _committed(name: str) -> suite.Case:
    return suite.load_case(COMMITTED, next(e for e in _manifest(COMMITTED)["cases"]
                                           if e["name"] == name))


def test_a_held_ball_stays_held():
    """sim.handover.held: both holders, the holding hand opened, arms and body moved."""
    from sims import handover as H
    held = _committed("sim.handover.held")
    s, nxt = held.inputs["states"], held.outputs["next_states"]
    assert set(s[:, H.HOLDER].tolist()) == {1, 2}
    assert np.array_equal(s[:, H.HOLDER], nxt[:, H.HOLDER]) and held.outputs["terminals"].all()
    opened = [H.R_OPEN if h == 1 else H.L_OPEN for h in s[:, H.HOLDER]]
    rows = np.arange(len(s))
    assert ((s[rows, opened] == 0) & (nxt[rows, opened] == 1)).sum() == 2  # opens, keeps it
    moved = (s[:, [H.RH, H.LH, H.HEADING]] != nxt[:, [H.RH, H.LH, H.HEADING]]).any(1)
    assert moved.sum() == 3


def test_the_handover_images_show_what_the_spec_lists():
    """obs.handover: tilted and not, heading 0 and 1, closed and open hands of both sides
    (in view), the human cut at the near plane, a held ball."""
    from sims import handover as H
    from sims import handover_view as V
    obs = _committed("obs.handover")
    states, img = obs.inputs["states"], obs.outputs["obs_u8"]
    sim = sims.make("handover")

    def shows(k, colour):
        return bool((img[k] == np.array(colour, np.uint8)[:, None, None]).all(0).any())

    assert {0, 3, 4} <= set(states[:, H.TILT].tolist()) and states[:, H.HEADING].max() > 0
    for side, opened in enumerate((H.R_OPEN, H.L_OPEN)):
        for flag in (0, 1):
            assert any(shows(k, V.HANDS[side]) and states[k, opened] == flag
                       for k in range(len(states))), (side, flag)
    cut = 0
    for s in states:
        w = sim.world(s)
        fz = w["camera"][1][2]
        feet = V.project(w["camera"], (*w["human"], 0.0), V.TAN_HALF, V.NEAR)[2]
        cut += fz < -1e-9 and (feet - 0.1) / -fz < 1.5  # the polygon's top below 1.5 m
    assert cut and states[:, H.HOLDER].any()


def test_float32_network_tolerances_admit_a_float64_implementation():
    """The float32 nets' tolerances hold for the float64 reference layers (layers.py) fed
    the same float32 weights: another summation order and precision still pass."""
    entry = next(c for c in _manifest(COMMITTED)["cases"] if c["name"] == "nn.grads.nav32")
    case = suite.load_case(COMMITTED, entry)
    x = {k: v.astype(np.float64) if v.dtype.kind == "f" else v for k, v in case.inputs.items()}
    q, cache = qnet.reference_forward({k: x[k] for k in qnet.PARAM_NAMES}, x["obs"],
                                      case.params["conv_stride"])
    loss, dq = qnet.l2_td_loss(q, x["actions"], x["y"])
    got = {"loss": np.float64(loss),
           **{f"grad.{k}": g for k, g in qnet.reference_backward(dq, cache).items()}}
    for f, want in case.outputs.items():
        r = compare_field(f, np.asarray(got[f]), want, case.tolerances[f])
        assert r.ok and r.used < 0.1, (f, r)


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=20),
       st.floats(0.0, 1e-3), st.floats(0.0, 1e-3), st.sampled_from([0.5, 2.0]))
def test_close_passes_within_and_fails_beyond_the_budget(want, atol, rtol, k):
    w = np.array(want)
    budget = atol + rtol * np.abs(w)
    if budget.min() < 1e-9:  # below float resolution the edge is not k * budget
        return
    got = w.copy()
    got[-1] += k * budget[-1]
    r = compare_field("x", got, w, suite.close(atol, rtol))
    assert r.ok == (k < 1)


def test_exact_and_special_values():
    t = np.array([True, False])
    assert compare_field("m", np.array([1, 0]), t, suite.exact()).ok  # 0/1 for bools
    assert not compare_field("m", np.array([1, 2]), t, suite.exact()).ok
    assert not compare_field("m", np.array([1.0, 0.0]), t, suite.exact()).ok
    assert not compare_field("a", np.array([1, 2]), np.array([1, 2, 3]), suite.exact()).ok
    w = np.array([np.inf, -np.inf, np.nan, 1.0])
    tol = suite.close(1e-9, 0.0)
    assert compare_field("s", w.copy(), w, tol).ok
    for bad in ([np.inf, np.inf, np.nan, 1.0], [1e300, -np.inf, np.nan, 1.0],
                [np.inf, -np.inf, 0.0, 1.0], [np.inf, -np.inf, np.nan, np.nan]):
        assert not compare_field("s", np.array(bad), w, tol).ok


def test_relative_error_only_where_the_expected_value_is_not_zero():
    tol = suite.close(1e-9, 1e-9)
    r = compare_field("x", np.array([np.inf, 1e300, 2.0]), np.array([0.0, 0.0, 2.0]), tol)
    assert not r.ok and r.max_rel is None  # only the zeros differ: no relative error
    r = compare_field("x", np.array([1.0, 3.0]), np.array([0.0, 2.0]), tol)
    assert r.max_rel == 0.5
    assert compare_field("m", np.array([True]), np.array([False]), suite.exact()).max_rel is None
    assert files.ALLOWED_DTYPES[-1] == "float64"
