"""Q-network checkpoints: bit-exact round trips, and one-line errors for every bad file."""

import os
import zipfile

import numpy as np
import pytest

from refdop.config import Config, to_dict
from refdop.errors import RefdopError
from refdop.nn import QNetwork
from refdop.nn.checkpoint import load_checkpoint, save_checkpoint


@pytest.fixture
def net():
    return QNetwork(obs_shape=(1, 32, 32), n_actions=125, rng=np.random.default_rng(0))


def _obs(shape, B=4):
    return np.random.default_rng(1).random((B, *shape)).astype(np.float32)


@pytest.mark.parametrize("shape, dtype", [((1, 32, 32), np.float32), ((1, 64, 64), np.float32),
                                          ((2, 9, 7), np.float64)])
def test_round_trip_is_bit_exact(tmp_path, shape, dtype):
    net = QNetwork(obs_shape=shape, n_actions=5, hidden=16, dtype=dtype,
                   rng=np.random.default_rng(2))
    net.params["conv.b"][:] = 0.25  # not the initial value, so the test sees it stored
    config = to_dict(Config())
    path = tmp_path / "q.npz"
    save_checkpoint(path, net, config=config, extra={"task": "nav", "seed": 3})
    loaded, cfg, extra = load_checkpoint(path)
    assert cfg == config and extra == {"task": "nav", "seed": 3}
    assert (loaded.obs_shape, loaded.n_actions, loaded.hidden, loaded.conv_stride,
            loaded.dtype) == (net.obs_shape, 5, 16, net.conv_stride, np.dtype(dtype))
    for k in net.params:
        np.testing.assert_array_equal(loaded.params[k], net.params[k])
    x = _obs(shape).astype(dtype)
    np.testing.assert_array_equal(loaded.q_values(x), net.q_values(x))
    assert os.listdir(tmp_path) == ["q.npz"]  # no temporary file left behind


def test_defaults_config_none_extra_empty(tmp_path, net):
    save_checkpoint(tmp_path / "q.npz", net)
    _, cfg, extra = load_checkpoint(tmp_path / "q.npz", expect_obs_shape=(1, 32, 32),
                                    expect_n_actions=125)
    assert cfg is None and extra == {}


def _members(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _assert_one_line(path, match, **kwargs):
    with pytest.raises(RefdopError) as e:
        load_checkpoint(path, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"checkpoint {path}: "), msg
    assert match in msg, msg


def test_missing_file(tmp_path):
    _assert_one_line(tmp_path / "none.npz", "no such file")


def test_truncated_and_corrupt_files(tmp_path, net):
    good = tmp_path / "q.npz"
    save_checkpoint(good, net)
    data = good.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    _assert_one_line(cut, "not a readable .npz file")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    _assert_one_line(junk, "not a readable .npz file")
    flipped = bytearray(data)
    flipped[len(data) // 3: len(data) // 3 + 64] = bytes(64)  # zero a stretch inside a member
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(RefdopError) as e:
        load_checkpoint(bad)
    assert "\n" not in str(e.value) and str(bad) in str(e.value)


def test_unknown_version_and_foreign_npz(tmp_path, net):
    path = tmp_path / "q.npz"
    save_checkpoint(path, net)
    m = _members(path)
    m["format_version"] = np.array(2, np.int64)
    v2 = tmp_path / "v2.npz"
    np.savez(v2, **m)
    _assert_one_line(v2, "unknown format_version 2; this refdop reads 1")
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    _assert_one_line(other, "not a refdop Q-network checkpoint")
    del m["param.fc2.b"]
    m["format_version"] = np.array(1, np.int64)
    short = tmp_path / "short.npz"
    np.savez(short, **m)
    _assert_one_line(short, "member param.fc2.b is missing")


def test_mismatched_shapes(tmp_path, net):
    path = tmp_path / "q.npz"
    save_checkpoint(path, net)
    m = _members(path)
    m["param.fc1.w"] = np.zeros((64, 4096), np.float32)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **m)
    _assert_one_line(bad, "param fc1.w has shape (64, 4096), expected (64, 2048)")
    m = _members(path)
    m["param.fc2.w"] = m["param.fc2.w"].astype(np.float64)
    np.savez(bad, **m)
    _assert_one_line(bad, "param fc2.w has dtype float64, expected float32")
    m = _members(path)
    m["param.fc1.b"][0] = np.nan
    np.savez(bad, **m)
    _assert_one_line(bad, "param fc1.b contains nan or inf")


def test_expected_architecture(tmp_path, net):
    path = tmp_path / "q.npz"
    save_checkpoint(path, net)
    _assert_one_line(path, "obs_shape (1, 32, 32), expected (1, 64, 64)",
                     expect_obs_shape=(1, 64, 64))
    _assert_one_line(path, "n_actions 125, expected 10", expect_n_actions=10)


def test_save_errors(tmp_path, net):
    with pytest.raises(RefdopError, match="config is not JSON-serialisable"):
        save_checkpoint(tmp_path / "q.npz", net, config={"x": object()})
    with pytest.raises(RefdopError, match="cannot write"):
        save_checkpoint(tmp_path / "no" / "dir" / "q.npz", net)
    assert not (tmp_path / "q.npz").exists()


def test_file_is_a_plain_npz_without_pickles(tmp_path, net):
    path = tmp_path / "q.npz"
    save_checkpoint(path, net, config={"lr": 0.15})
    assert zipfile.is_zipfile(path)
    m = _members(path)  # np.load defaults to allow_pickle=False
    assert str(m["format"]) == "refdop-qnet" and int(m["format_version"]) == 1
    assert list(m["obs_shape"]) == [1, 32, 32] and str(m["dtype"]) == "float32"
