"""Integer arguments are range-checked before use: the seeds below 2**63 and at most
MAX_SEEDS of them, every config key at most its documented maximum, --workers and
--retries; a config whose memory or time estimate is absurd is refused up front, in one
line naming the key to lower, by `run` and `reproduce` alike."""

import dataclasses

import pytest
from faulthelp import cli, one_line

import sims
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment import harness, memory, validate
from refdop.reproduce.cli import main as reproduce
from refdop.run import main as run

GB = 2**30
TINY = ["nav", "--algo", "vanilla-uct", "--iterations", "1", "--seeds", "1", "--set", "T=1",
        "--set", "eval_episodes=1", "--set", "eval_horizon=2", "--quiet"]
MINI = ["--tasks", "nav", "--algos", "vanilla-uct", "--seeds", "1", "--iterations", "1",
        "--set", "T=1", "--set", "eval_episodes=1", "--set", "eval_horizon=2", "--quiet",
        "--workers", "1"]


@pytest.fixture
def nothing_built(monkeypatch):
    """Fail the test if a simulator is built: what is refused must be refused before."""
    def boom(*a, **k):
        raise AssertionError("the simulator was built before the refusal")

    monkeypatch.setattr(harness, "make_sim", boom)
    monkeypatch.setattr(sims, "make", boom)


@pytest.fixture
def eight_gb(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 8 * GB)


# --- seeds ----------------------------------------------------------------------------------
@pytest.mark.parametrize("args, needle", [
    (["--seeds", "100000000"], "--seeds must be an integer in [1, 10000], got 100000000"),
    (["--seed", str(2**63 - 1), "--seeds", "2"], "--seed must be an integer in [0, 2**63"),
    # the rest, a subprocess each, outside the suite's time budget
    *(pytest.param(*case, marks=pytest.mark.benchmark) for case in [
        (["--seeds", str(2**70)], f"--seeds must be an integer in [1, 10000], got {2**70}"),
        (["--seed", str(2**63)], "--seed must be an integer in [0, 2**63 - --seeds]"),
        (["--seed", str(2**70)], "--seed must be an integer in [0, 2**63 - --seeds]")]),
])
@pytest.mark.parametrize("command", ["refdop.run", "refdop.reproduce"])
def test_seeds_are_bounded_before_the_list_is_built(tmp_path, command, args, needle):
    base = TINY if command == "refdop.run" else MINI
    p = cli(command, *base, *args, "--out", str(tmp_path / "x"), timeout=90)
    assert p.returncode == 2
    one_line(p.stderr, needle)


def test_the_api_refuses_a_seed_of_2_to_the_63():
    with pytest.raises(RefdopError, match=r"^seed must be a non-negative integer .* below 2\*\*63"):
        validate.check_seed(2**63)
    assert validate.check_seed(2**63 - 1) == 2**63 - 1


# --- config keys at their maxima --------------------------------------------------------------
@pytest.mark.parametrize("setting, needle", [
    ("T=" + "9" * 400, "T must be at most 1000000000, got an integer of 400 digits"),
    (f"obs_size={10**30}", "obs_size must be at most 1024, got an integer of 31 digits"),
    ("obs_size=40000", "obs_size must be at most 1024, got 40000"),
    ("hidden=1000000000", "hidden must be at most 1048576, got 1000000000"),
    ("eval_episodes=10000000", "eval_episodes must be at most 1000000"),
])
@pytest.mark.parametrize("command", ["run", "reproduce"])
def test_a_key_above_its_maximum_is_refused_before_anything_is_built(
        tmp_path, capsys, nothing_built, command, setting, needle):
    if command == "run":
        rc = run([*TINY, "--set", setting, "--out", str(tmp_path / "x")])
    else:
        rc = reproduce([*MINI, "--set", setting, "--out", str(tmp_path / "x")])
    assert rc == 2
    one_line(capsys.readouterr().err, needle)
    assert not (tmp_path / "x" / "results.jsonl").exists()


@pytest.mark.parametrize("args, key", [
    (["--set", "passes=1000000000"], "passes"),
    (["--set", "descents=1000000000"], "descents"),
    *(pytest.param(*case, marks=pytest.mark.benchmark) for case in [
        (["--set", "T=1000000000"], "T"), (["--iterations", "10000000"], "iterations")]),
])
@pytest.mark.parametrize("algo", ["dop", "vanilla-uct"])
def test_an_absurd_time_estimate_is_refused_up_front(tmp_path, args, key, algo):
    if key == "passes" and algo != "dop":
        pytest.skip("only DOP's network trains over its dataset `passes` times")
    p = cli("refdop.run", "nav", "--algo", algo, "--seeds", "1", *args, "--quiet",
            "--out", str(tmp_path / "x"), timeout=120)
    assert p.returncode == 2
    one_line(p.stderr, f"lower {key} (now ")
    assert "of compute" in p.stderr or "of memory" in p.stderr


@pytest.mark.parametrize("setting, key", [("eval_descents=1000000", "eval_descents"),
                                          ("obs_size=1024", "obs_size")])
def test_the_memory_advice_names_the_key_that_was_raised(tmp_path, capsys, setting, key,
                                                         monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: GB // 4)
    assert run(["nav", "--seeds", "1", "--set", setting, "--quiet",
                "--out", str(tmp_path / "x")]) == 2
    err = one_line(capsys.readouterr().err, "of memory")
    assert err.rstrip().endswith(f"lower {key} (now {setting.split('=')[1]})"), err


def test_the_time_advice_names_the_key_that_was_raised():
    c = dataclasses.replace(cfg.preset("nav"), passes=10**9)
    assert validate.key_to_shorten(c, sims.make("nav"), "dop") == "passes"
    with pytest.raises(RefdopError, match=r"of compute .*; lower passes \(now 1000000000\)$"):
        validate.check_time(c, sims.make("nav"), "dop")


def test_the_paper_configs_are_far_below_the_time_limit():
    for task in ("nav", "fetch", "handover"):
        c, sim = cfg.preset(task), sims.make(task)
        for algo in ("dop", "vanilla-uct", "random-uct", "qcp", "dqn", "td-search"):
            assert validate.run_seconds(c, sim, algo) < validate.MAX_RUN_SECONDS / 1000


def test_reproduce_refuses_a_config_that_cannot_fit_before_dispatch(tmp_path, capsys, eight_gb):
    out = tmp_path / "x"
    rc = reproduce([*MINI, "--algos", "dop", "--set", "hidden=1000000", "--out", str(out)])
    assert rc == 2
    one_line(capsys.readouterr().err, "DOP on nav needs about", "lower hidden (now 1000000)")
    assert not (out / "results.jsonl").exists() and not (out / "manifest.json").exists()


# --- the other integer arguments ----------------------------------------------------------------
@pytest.mark.parametrize("command, args, needle", [
    ("run", ["--workers", "0"], "--workers must be an integer >= 1, got 0"),
    ("run", ["--workers", "1000000000"], "--workers must be an integer in [1, 1024]"),
    ("reproduce", ["--workers", "1000000000"], "--workers must be an integer in [1, 1024]"),
    ("reproduce", ["--retries", "1000000000000"], "--retries must be an integer in [0, 100]"),
    ("reproduce", ["--seeds", "x"], "invalid int value: 'x'"),
    ("run", ["--iterations", "0"], "iterations must be an integer >= 1, got 0"),
])
def test_other_integer_arguments_are_one_line(tmp_path, capsys, command, args, needle):
    base = TINY if command == "run" else MINI
    rc = (run if command == "run" else reproduce)([*base, *args, "--out", str(tmp_path / "x")])
    assert rc == 2
    one_line(capsys.readouterr().err, needle)
