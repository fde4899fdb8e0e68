"""Files that are well-formed JSON but wrong, or re-digested after an edit: every field of
every file refdop reads back is checked before use (refdop.storage.schema), within the
parser's bounds (refdop.storage.jsonio), and each fault is one line naming file:line and
the field, exit 2. A torn last line is dropped only when it does not parse."""

import contextlib
import io
import json
import os

import pytest
from faulthelp import (
    REPRO,
    RUN,
    by_key,
    copy,
    edit_line,
    edit_manifest,
    finished_repro,
    finished_run,
    nested,
    one_line,
    rows,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from refdop.reproduce.cli import main as reproduce
from refdop.run import main as run


def run_in(out, capsys, *extra):
    rc = run([*RUN, *extra, "--out", str(out)])
    return rc, capsys.readouterr().err


@pytest.fixture
def swept(tmp_path):
    return copy(finished_run(), tmp_path / "run")


def res(out):
    return os.path.join(out, "results.jsonl")


# --- results.jsonl ---------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["abc", [1]], ids=["string", "list"])
def test_a_bad_timing_total_is_one_line(swept, capsys, value):
    edit_line(res(swept), 3, lambda r: r["timing"].__setitem__("total", value))
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:3: field timing.total must be a number")


def test_a_nan_metric_is_one_line(swept, capsys):
    edit_line(res(swept), 2, lambda r: r["metrics"].__setitem__("reward", float("nan")),
              text=lambda r: json.dumps(r, sort_keys=True))  # json.dumps writes NaN
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:2: NaN is not a number JSON allows")


@pytest.mark.parametrize("metric, value, needle", [
    ("reward", "abc", "field metrics.reward must be a finite number, got 'abc'"),
    ("states_explored", None, "field metrics.states_explored must be an integer in [0, "),
    ("success", 2.5, "field metrics.success must be a number in [0, 1], got 2.5"),
])
def test_a_redigested_bad_metric_is_one_line(swept, capsys, metric, value, needle):
    edit_line(res(swept), 4, lambda r: r["metrics"].__setitem__(metric, value), redigest=True)
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, f"results.jsonl:4: {needle}")


def test_an_iteration_of_5000_digits_is_one_line(swept, capsys):
    edit_line(res(swept), 1, lambda r: None,
              text=lambda r: json.dumps(r, sort_keys=True).replace('"iteration": 1',
                                                                    '"iteration": ' + "7" * 5000))
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:1: an integer of 5000 digits")


def test_a_line_of_100000_nested_arrays_is_one_line(swept, capsys):
    with open(res(swept), "a", encoding="utf-8") as fh:
        fh.write(nested(100_000) + "\n")
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:5: nested deeper than")


def test_an_unknown_key_of_a_redigested_line_is_one_line(swept, capsys):
    edit_line(res(swept), 1, lambda r: r.__setitem__("extra", 1))
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:1: the results line has an unknown field 'extra'")


# --- the torn last line ----------------------------------------------------------------------
def test_a_complete_edited_last_line_without_its_newline_is_reported(swept, capsys):
    path = res(swept)
    edit_line(path, 4, lambda r: r["metrics"].__setitem__("reward", 1.0))
    data = open(path, "rb").read()
    open(path, "wb").write(data[:-1])  # as if the kill came just before the newline
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:4: the line does not match its digest")
    assert open(path, "rb").read() == data[:-1] + b"\n"  # kept, completed; nothing lost


def test_a_complete_last_line_without_its_newline_is_kept(swept, capsys):
    path = res(swept)
    data = open(path, "rb").read()
    open(path, "wb").write(data[:-1])
    rc, err = run_in(swept, capsys)
    assert rc == 0, err
    assert open(path, "rb").read() == data


# --- manifest.json ---------------------------------------------------------------------------
def test_a_redigested_manifest_with_a_list_config_is_one_line(swept, capsys):
    edit_manifest(os.path.join(swept, "manifest.json"), lambda m: m.__setitem__("config", [1]))
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "manifest.json: field config must be an object, got [1]")


def test_a_manifest_nested_100000_deep_is_one_line(swept, capsys):
    with open(os.path.join(swept, "manifest.json"), "w", encoding="utf-8") as fh:
        fh.write('{"format": "refdop-sweep", "config": ' + nested(100_000) + "}")
    rc, err = run_in(swept, capsys)
    assert rc == 2
    one_line(err, "manifest.json: nested deeper than")


# --- the reproduction's files ----------------------------------------------------------------
@pytest.fixture
def reproduced(tmp_path):
    return copy(finished_repro(), tmp_path / "repro")


def repro_in(out, capsys):
    rc = reproduce([*REPRO, "--workers", "1", "--out", str(out)])
    return rc, capsys.readouterr().err


@pytest.mark.benchmark
def test_a_string_in_timing_of_a_reproduction_is_one_line(reproduced, capsys):
    edit_line(res(reproduced), 1, lambda r: r["timing"].__setitem__("total", "abc"))
    rc, err = repro_in(reproduced, capsys)
    assert rc == 2
    one_line(err, "results.jsonl:1: field timing.total must be a number")


def test_a_deep_reproduction_manifest_is_one_line(reproduced, capsys):
    with open(os.path.join(reproduced, "manifest.json"), "w", encoding="utf-8") as fh:
        fh.write('{"format": "refdop-reproduce", "tasks": ' + nested(100_000) + "}")
    rc, err = repro_in(reproduced, capsys)
    assert rc == 2
    one_line(err, "manifest.json: nested deeper than")


def test_redigested_tasks_as_a_list_is_one_line(reproduced, capsys):
    edit_manifest(os.path.join(reproduced, "manifest.json"),
                  lambda m: m.__setitem__("tasks", [m["tasks"]["nav"]]),
                  digested=("format", "version", "tasks"))
    rc, err = repro_in(reproduced, capsys)
    assert rc == 2
    one_line(err, "manifest.json: field tasks must be an object")


@pytest.mark.parametrize("log", ["units.jsonl", "invocations.jsonl"])
def test_non_utf8_bytes_in_a_log_are_one_line(reproduced, capsys, log):
    with open(os.path.join(reproduced, log), "ab") as fh:
        fh.write(b'{"task": "\xff\xfe"}\n')
    before = open(res(reproduced), "rb").read()
    rc, err = repro_in(reproduced, capsys)
    assert rc == 2
    one_line(err, f"{log}:", "not UTF-8")
    assert open(res(reproduced), "rb").read() == before


def test_a_bad_field_in_a_log_is_one_line_and_a_torn_entry_is_cut(reproduced, capsys):
    path = os.path.join(reproduced, "units.jsonl")
    text = open(path, encoding="utf-8").read()
    open(path, "w", encoding="utf-8").write(text + '{"task": "nav", "alg')  # torn by a kill
    rc, err = repro_in(reproduced, capsys)
    assert rc == 0, err
    assert open(path, encoding="utf-8").read().startswith(text)
    edit_line(path, 1, lambda e: e.__setitem__("seconds", "abc"))
    rc, err = repro_in(reproduced, capsys)
    assert rc == 2
    one_line(err, "units.jsonl:1: field seconds must be a number", "delete the line")


# --- fuzz: random JSON in every field --------------------------------------------------------
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                max_size=3),
    max_leaves=6)


def _fields(row: dict) -> list[tuple[str, ...]]:
    out = [(k,) for k in row]
    for k in ("metrics", "timing", "config", "sim"):
        if isinstance(row.get(k), dict):
            out += [(k, sub) for sub in sorted(row[k])][:12]
    return out


def _set(d: dict, path: tuple[str, ...], value) -> None:
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


def _resume(out) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = run([*RUN, "--algo", "vanilla-uct", "--out", str(out)])
    return rc, err.getvalue()


def _clean_or_one_line(rc: int, err: str, out) -> None:
    assert "Traceback" not in err, err
    if rc == 2:
        assert err.count("\n") == 1 and err.startswith("refdop: error: "), err
        return
    assert rc == 0, err
    want = {("nav", "vanilla-uct", s, i) for s in (0, 1) for i in (1, 2)}
    assert want <= set(by_key(res(out)))  # a clean resume: every line, once


@pytest.mark.benchmark
@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), value=json_values, redigest=st.booleans())
def test_any_value_in_any_field_of_a_results_line(tmp_path_factory, data, value, redigest):
    out = copy(finished_run("vanilla-uct"), tmp_path_factory.mktemp("fuzz") / "run")
    row = rows(res(out))[2]
    field = data.draw(st.sampled_from(_fields(row)), label="field")
    edit_line(res(out), 3, lambda r: _set(r, field, value), redigest=redigest)
    _clean_or_one_line(*_resume(out), out)


@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), value=json_values)
def test_any_value_in_any_field_of_a_redigested_manifest(tmp_path_factory, data, value):
    out = copy(finished_run("vanilla-uct"), tmp_path_factory.mktemp("fuzz") / "run")
    path = os.path.join(out, "manifest.json")
    field = data.draw(st.sampled_from(_fields(json.load(open(path)))), label="field")
    edit_manifest(path, lambda m: _set(m, field, value))
    _clean_or_one_line(*_resume(out), out)
