"""sims.disk_cache: computed once, read back bit for bit, recomputed when the file is bad,
the sources change or caching is off; and the two tables refdop keeps there."""

import numpy as np
import pytest

from refdop import exact
from sims import disk_cache, fetch

NAMES = ("a", "b")


def _maker(calls):
    def make():
        calls.append(1)
        return {"a": np.arange(6, dtype=np.int16).reshape(2, 3), "b": np.array([0.1, np.pi])}
    return make


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(disk_cache.ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_computed_once_and_read_back_bit_for_bit(cache):
    calls = []
    first = disk_cache.cached("t", "k", ("sims/base.py",), NAMES, _maker(calls))
    again = disk_cache.cached("t", "k", ("sims/base.py",), NAMES, _maker(calls))
    assert len(calls) == 1 and len(list(cache.iterdir())) == 1
    for k in NAMES:
        assert again[k].dtype == first[k].dtype and again[k].tobytes() == first[k].tobytes()
    disk_cache.cached("t", "other key", ("sims/base.py",), NAMES, _maker(calls))
    disk_cache.cached("t", "k", ("sims/nav.py",), NAMES, _maker(calls))  # other sources
    assert len(calls) == 3


@pytest.mark.parametrize("bad", [b"", b"not a zip", None])
def test_a_bad_file_is_computed_again_and_replaced(cache, bad):
    calls = []
    disk_cache.cached("t", "k", (), NAMES, _maker(calls))
    path = disk_cache.path_of("t", "k", ())
    if bad is None:  # a valid .npz that lacks an array
        np.savez(path, a=np.zeros(1))  # the path ends in .npz: written as it is
    else:
        with open(path, "wb") as fh:
            fh.write(bad)
    out = disk_cache.cached("t", "k", (), NAMES, _maker(calls))
    assert len(calls) == 2 and out["b"][1] == np.pi
    assert disk_cache.cached("t", "k", (), NAMES, _maker(calls))["a"].shape == (2, 3)
    assert len(calls) == 2


def test_off_and_unwritable_still_compute(cache, monkeypatch, tmp_path):
    calls = []
    monkeypatch.setenv(disk_cache.ENV, "off")
    disk_cache.cached("t", "k", (), NAMES, _maker(calls))
    disk_cache.cached("t", "k", (), NAMES, _maker(calls))
    assert len(calls) == 2 and not cache.exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv(disk_cache.ENV, str(blocker / "sub"))  # under a file: not creatable
    assert disk_cache.cached("t", "k", (), NAMES, _maker(calls))["a"][1, 2] == 5


def test_make_must_return_the_names(cache):
    with pytest.raises(ValueError, match="expected"):
        disk_cache.cached("t", "k", (), ("a",), lambda: {"b": np.zeros(1)})


def test_the_exact_table_from_disk_equals_a_fresh_build(cache):
    import sims

    sim = sims.make("nav")
    exact.clear_cache()
    built = exact.transitions(sim)  # computed and stored
    exact.clear_cache()
    read = exact.transitions(sim)  # read back
    fresh = exact._build_transitions(sim)
    assert len(list(cache.glob("exact-nav-*.npz"))) == 1
    for f in exact._TABLE_FIELDS:
        for t in (built, read):
            assert np.array_equal(getattr(t, f), getattr(fresh, f)), f
            assert getattr(t, f).dtype == getattr(fresh, f).dtype
            assert not getattr(t, f).flags.writeable
    assert read.noise == fresh.noise and read.n_actions == fresh.n_actions
    exact.clear_cache()


def test_the_fetch_ik_table_from_disk_equals_a_fresh_solve(cache):
    fetch._ik_table.cache_clear()
    q, err = fetch._ik_table()
    fetch._ik_table.cache_clear()
    q2, err2 = fetch._ik_table()
    assert len(list(cache.glob("fetch-ik-*.npz"))) == 1
    ix, iz, ip = 3, 5, 2
    t = np.array([[fetch.ORIGIN[0] + fetch.STEP * ix, fetch.ORIGIN[2] + fetch.STEP * iz,
                   fetch.ANGLE_STEP * (ip - fetch.DIMS[3] // 2)]])
    qf, ef = fetch.fetch_ik.dls_ik(t)
    assert q2.tobytes() == q.tobytes() and err2.tobytes() == err.tobytes()
    assert np.array_equal(q2[ix, iz, ip], qf[0]) and err2[ix, iz, ip] == ef[0]
    fetch._ik_table.cache_clear()
