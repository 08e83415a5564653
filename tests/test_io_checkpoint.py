"""Checkpoint directories: weights.npz + metadata.json (+ train_state.npz)."""

from __future__ import annotations

import json
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mastl_cli.errors import MastlError
from mastl_cli.io import checkpoint as ckpt
from mastl_cli.io.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_train_state,
    restore_like,
    save_checkpoint,
)

KIND = "controller/gcbf+"
NETWORK = {"hidden": [8, 8], "gnn_layers": 1}


def _weights():
    return {
        "cbf": {"gnn": {"message": {"layer_0": {"kernel": np.arange(6, dtype=np.float32)
                                                .reshape(2, 3),
                                                "bias": np.zeros(3, np.float32)}}},
                "scale": np.float32(2.5)},
        "actor": {"steps": np.array(7, np.int32), "table": np.arange(4, dtype=np.int32)},
    }


def _meta(**extra):
    return {"kind": KIND, "env": "si", "network": dict(NETWORK),
            "training": {"lr": 1e-3, "steps": 10}, **extra}


def _assert_tree_equal(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        assert type(x) is type(y)
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def _listing(directory):
    return sorted(os.listdir(directory))


def test_round_trip_nested_dicts(tmp_path):
    directory = tmp_path / "ckpt"
    save_checkpoint(directory, _weights(), _meta(spec_sha256="ab" * 32, wall_time_s=1.5))
    assert _listing(directory) == ["metadata.json", "weights.npz"]
    weights, meta = load_checkpoint(directory, kind=KIND,
                                    expect={"env": "si", "network": NETWORK})
    original = _weights()
    original["cbf"]["scale"] = np.asarray(original["cbf"]["scale"])  # scalars come back 0-d
    _assert_tree_equal(weights, original)
    assert meta["format"] == "mastl-checkpoint" and meta["format_version"] == 1
    assert meta["kind"] == KIND and meta["spec_sha256"] == "ab" * 32
    assert meta["network"] == NETWORK and meta["training"]["steps"] == 10
    assert "mastl_version" in meta
    with np.load(directory / "weights.npz", allow_pickle=False) as npz:  # plain npz for numpy
        assert "cbf/gnn/message/layer_0/kernel" in npz.files


def test_template_restores_structure_and_types(tmp_path):
    params = {"layers": [{"w": jnp.ones((2, 2)), "b": jnp.zeros(2)}, {"w": jnp.ones((2, 1))}],
              "scale": 1.5, "bf": jnp.ones(3, jnp.bfloat16)}
    save_checkpoint(tmp_path / "c", params, _meta())
    restored, _ = load_checkpoint(tmp_path / "c", kind=KIND, template=params)
    _assert_tree_equal(restored, params)
    plain, _ = load_checkpoint(tmp_path / "c", kind=KIND)  # no template: index keys
    assert set(plain["layers"]) == {"0", "1"}


def test_empty_weights(tmp_path):
    save_checkpoint(tmp_path / "c", {}, _meta())
    weights, _ = load_checkpoint(tmp_path / "c", kind=KIND)
    assert weights == {}
    assert load_checkpoint(tmp_path / "c", kind=KIND, template={})[0] == {}


def _adamw_state():
    params = {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3)}
    optimizer = optax.adamw(1e-2)
    state = optimizer.init(params)
    grads = jax.tree_util.tree_map(lambda p: 0.1 * p + 1.0, params)
    updates, state = optimizer.update(grads, state, params)
    return optax.apply_updates(params, updates), state


def test_train_state_round_trip_optax_and_keys(tmp_path):
    params, opt_state = _adamw_state()
    train_state = {"opt_state": opt_state, "key": jax.random.PRNGKey(3),
                   "typed_key": jax.random.split(jax.random.key(4), 2), "step": 1,
                   "buffer": np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)}
    save_checkpoint(tmp_path / "c", params, _meta(), train_state=train_state)
    assert (tmp_path / "c" / "train_state.npz").is_file()
    template = {"opt_state": optax.adamw(1e-2).init(params), "key": jax.random.PRNGKey(0),
                "typed_key": jax.random.split(jax.random.key(0), 2), "step": 0,
                "buffer": np.zeros((5, 2), np.float32)}
    restored = load_train_state(tmp_path / "c", template)
    assert restored["step"] == 1 and type(restored["step"]) is int
    assert int(restored["opt_state"][0].count) == 1
    assert jax.random.key_impl(restored["typed_key"]) == jax.random.key_impl(template["typed_key"])
    np.testing.assert_array_equal(jax.random.key_data(restored["typed_key"]),
                                  jax.random.key_data(train_state["typed_key"]))
    without_keys = {k: v for k, v in restored.items() if k != "typed_key"}
    _assert_tree_equal(without_keys, {k: v for k, v in train_state.items() if k != "typed_key"})
    # resuming gives bit-identical next steps
    optimizer = optax.adamw(1e-2)
    grads = jax.tree_util.tree_map(jnp.ones_like, params)
    a, _ = optimizer.update(grads, opt_state, params)
    b, _ = optimizer.update(grads, restored["opt_state"], params)
    _assert_tree_equal(a, b)


def test_train_state_absent_and_stale_removed(tmp_path):
    params, opt_state = _adamw_state()
    save_checkpoint(tmp_path / "c", params, _meta(), train_state={"o": opt_state})
    save_checkpoint(tmp_path / "c", params, _meta())  # overwrite without a train state
    assert _listing(tmp_path / "c") == ["metadata.json", "weights.npz"]
    assert load_train_state(tmp_path / "c", {"o": opt_state}) is None


def test_train_state_template_mismatch(tmp_path):
    params, opt_state = _adamw_state()
    save_checkpoint(tmp_path / "c", params, _meta(), train_state=opt_state)
    other = optax.sgd(0.1, momentum=0.9).init(params)
    with pytest.raises(CheckpointError, match="training state of checkpoint"):
        load_train_state(tmp_path / "c", other)


@pytest.mark.parametrize("kwargs, pattern", [
    ({"kind": "planner/gnn-ode"}, r"holds a controller/gcbf\+, not a planner/gnn-ode"),
    ({"kind": KIND, "expect": {"env": "dubins"}},
     r"was trained for env 'si', not 'dubins'; pass --controller-checkpoint for a dubins "
     r"controller$"),
    ({"kind": KIND, "expect": {"network": {"hidden": [16, 16]}}},
     r"has network\.hidden \[8, 8\], not \[16, 16\]"),
    ({"kind": KIND, "expect": {"network": {"heads": 2}}}, r"records no network\.heads"),
    ({"kind": KIND, "expect": {"training": {"steps": 10.5}}}, r"training\.steps 10, not 10\.5"),
])
def test_mismatch_refused(tmp_path, kwargs, pattern):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    with pytest.raises(CheckpointError, match=pattern) as info:
        load_checkpoint(tmp_path / "c", option="--controller-checkpoint", **kwargs)
    assert isinstance(info.value, MastlError) and "\n" not in str(info.value)


def test_expect_numbers_compare_by_value(tmp_path):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    load_checkpoint(tmp_path / "c", kind=KIND, expect={"training": {"steps": 10.0},
                                                       "network": {"hidden": (8, 8)}})


def test_template_shape_dtype_and_name_checks(tmp_path):
    save_checkpoint(tmp_path / "c", {"w": np.zeros((2, 3), np.float32)}, _meta())
    with pytest.raises(CheckpointError, match=r"'w' with shape \(2, 3\) float32 but the model "
                                              r"needs shape \(4, 3\) float32"):
        load_checkpoint(tmp_path / "c", kind=KIND, template={"w": np.zeros((4, 3), np.float32)})
    with pytest.raises(CheckpointError, match="float64"):
        load_checkpoint(tmp_path / "c", kind=KIND, template={"w": np.zeros((2, 3))})
    with pytest.raises(CheckpointError, match="no array 'v'"):
        load_checkpoint(tmp_path / "c", kind=KIND, template={"w": np.zeros((2, 3), np.float32),
                                                             "v": np.zeros(1)})
    with pytest.raises(CheckpointError, match="holds array 'w' that the model has no place"):
        load_checkpoint(tmp_path / "c", kind=KIND, template={})


def test_restore_like_directly():
    tree = (np.zeros(2, np.float32), {"a": np.int32(3)})
    arrays = ckpt.flatten_pytree(tree)
    assert sorted(arrays) == ["0", "1/a"]
    _assert_tree_equal(restore_like(tree, arrays), tree)


def test_missing_directory_file_and_parent(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope", kind=KIND)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=r"is not a mastl checkpoint \(no metadata\.json\); "
                                              r"pass a directory written by mastl"):
        load_checkpoint(tmp_path / "empty", kind=KIND)
    (tmp_path / "file").write_text("x")
    with pytest.raises(CheckpointError, match="not a directory"):
        load_checkpoint(tmp_path / "file", kind=KIND)
    with pytest.raises(CheckpointError, match="folder .* does not exist"):
        save_checkpoint(tmp_path / "a" / "b", _weights(), _meta())
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    os.unlink(tmp_path / "c" / "weights.npz")
    with pytest.raises(CheckpointError, match=r"incomplete \(no weights\.npz\)"):
        load_checkpoint(tmp_path / "c", kind=KIND)


def test_damaged_metadata(tmp_path):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    path = tmp_path / "c" / "metadata.json"
    path.write_text(path.read_text()[:20])
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(tmp_path / "c", kind=KIND)
    path.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(CheckpointError, match="is not a mastl checkpoint"):
        load_checkpoint(tmp_path / "c", kind=KIND)
    path.write_text(json.dumps({"format": "mastl-checkpoint", "format_version": 99,
                                "kind": KIND}))
    with pytest.raises(CheckpointError, match="newer mastl"):
        load_checkpoint(tmp_path / "c", kind=KIND)


def _drop_hashes(directory):
    path = directory / "metadata.json"
    record = json.loads(path.read_text())
    record["files"] = {}
    path.write_text(json.dumps(record))


def test_truncated_npz(tmp_path):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    path = tmp_path / "c" / "weights.npz"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="inconsistent"):  # caught by the recorded hash
        load_checkpoint(tmp_path / "c", kind=KIND)
    _drop_hashes(tmp_path / "c")
    with pytest.raises(CheckpointError, match="damaged or truncated"):
        load_checkpoint(tmp_path / "c", kind=KIND)


def test_object_arrays_refused(tmp_path):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    _drop_hashes(tmp_path / "c")
    np.savez(tmp_path / "c" / "weights.npz", w=np.array([{"evil": 1}, None], dtype=object))
    with pytest.raises(CheckpointError, match="Python objects"):
        load_checkpoint(tmp_path / "c", kind=KIND)
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "d", {"w": np.array([None], dtype=object)}, _meta())


def _write_array_failing_at(call):
    """np.lib.format.write_array that raises a disk-full error on its `call`-th use."""
    real = np.lib.format.write_array
    count = [0]

    def write_array(*args, **kwargs):
        count[0] += 1
        if count[0] == call:
            raise OSError(28, "No space left on device")
        return real(*args, **kwargs)
    return write_array


def test_failed_write_leaves_no_metadata_or_temp_files(tmp_path, monkeypatch):
    monkeypatch.setattr(np.lib.format, "write_array", _write_array_failing_at(2))
    with pytest.raises(OSError):
        save_checkpoint(tmp_path / "c", _weights(), _meta())  # midway through weights.npz
    assert _listing(tmp_path / "c") == []
    # weights.npz (4 arrays) written, then train_state.npz fails: still no metadata.json
    monkeypatch.setattr(np.lib.format, "write_array", _write_array_failing_at(6))
    with pytest.raises(OSError):
        save_checkpoint(tmp_path / "c", _weights(), _meta(),
                        train_state={"s": np.zeros(2), "t": np.ones(2)})
    assert _listing(tmp_path / "c") == ["weights.npz"]
    with pytest.raises(CheckpointError, match="no metadata.json"):
        load_checkpoint(tmp_path / "c", kind=KIND)


def test_interrupted_overwrite_detected(tmp_path, monkeypatch):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    changed = _weights()
    changed["actor"]["table"] = changed["actor"]["table"] + 1

    monkeypatch.setattr(ckpt, "atomic_output", _fail_on("metadata.json", ckpt.atomic_output))
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "c", changed, _meta())
    assert _listing(tmp_path / "c") == ["metadata.json", "weights.npz"]  # no temp files
    with pytest.raises(CheckpointError, match=r"weights\.npz does not match metadata\.json"):
        load_checkpoint(tmp_path / "c", kind=KIND)


def _fail_on(name, real):
    def wrapper(path, *args, **kwargs):
        if os.path.basename(path) == name:
            raise KeyboardInterrupt
        return real(path, *args, **kwargs)
    return wrapper


def test_written_npz_has_only_npy_members(tmp_path):
    save_checkpoint(tmp_path / "c", _weights(), _meta())
    with zipfile.ZipFile(tmp_path / "c" / "weights.npz") as archive:
        assert all(name.endswith(".npy") for name in archive.namelist())
