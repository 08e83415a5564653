"""Model checkpoints: a directory holding weights.npz, metadata.json and optionally train_state.npz.

Layout (format "mastl-checkpoint", version 1):
  weights.npz       the parameters pytree as named arrays; a name is the '/'-joined path of the
                    leaf ("cbf/gnn/message/layer_0/kernel"); list and tuple items are named by
                    their index, NamedTuple fields by their name
  train_state.npz   optional: everything a training run needs to resume (optimizer state, RNG
                    key, step counter, buffers), any pytree, named the same way
  metadata.json     {"format", "format_version", "kind", "mastl_version", "env", "network",
                    "training", ...caller's keys..., "files": {name: {"sha256"}}}

The .npz files are zip archives of .npy arrays written and read without pickle, so object
arrays are refused both ways. Every file is written atomically, and metadata.json last; it
records the sha256 of the array files, so a reader never pairs metadata with weights from a
different (interrupted) save.

Loading without a template gives the weights back as nested dicts (list indices become string
keys); pass a template pytree (`restore_like`) to get the original structure, with every
leaf's shape and dtype checked.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.tree_util as jtu
import numpy as np

from mastl_cli import __version__ as MASTL_VERSION
from mastl_cli.errors import MastlError
from mastl_cli.io.atomic import atomic_output

FORMAT = "mastl-checkpoint"
VERSION = 1
WEIGHTS_FILE = "weights.npz"
TRAIN_STATE_FILE = "train_state.npz"
METADATA_FILE = "metadata.json"
RESERVED_KEYS = ("format", "format_version", "mastl_version", "files")

_NOT_A_CHECKPOINT_HINT = "pass a directory written by mastl train-controller or mastl train"
_RESAVE_HINT = "re-run the training command to write the checkpoint again"


class CheckpointError(MastlError):
    """A checkpoint directory that cannot be written, read, or used for the model asked for."""


# ----------------------------------------------------------------------------------------------
# Flattening pytrees to named arrays and back


def _path_part(entry: Any) -> str:
    if isinstance(entry, jtu.DictKey):
        key = entry.key
        if not isinstance(key, (str, int)) or isinstance(key, bool):
            raise TypeError(f"checkpoint pytrees need str or int dict keys, got {key!r}")
        return str(key)
    if isinstance(entry, jtu.SequenceKey):
        return str(entry.idx)
    if isinstance(entry, jtu.GetAttrKey):
        return entry.name
    if isinstance(entry, jtu.FlattenedIndexKey):
        return str(entry.key)
    raise TypeError(f"cannot name pytree path entry {entry!r} in a checkpoint")


def _leaf_name(path: tuple) -> str:
    parts = [_path_part(entry) for entry in path]
    for part in parts:
        if part == "" or "/" in part:
            raise ValueError(f"checkpoint pytree key {part!r} (in {'/'.join(parts)!r}) must be "
                             "non-empty and contain no '/'")
    return "/".join(parts)


def _is_prng_key(leaf: Any) -> bool:
    dtype = getattr(leaf, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _to_numpy(leaf: Any, name: str) -> np.ndarray:
    if _is_prng_key(leaf):
        leaf = jax.random.key_data(leaf)  # typed keys are stored as their raw uint32 data
    array = np.asarray(leaf)
    if array.dtype.hasobject:
        raise TypeError(f"checkpoint leaf {name!r} is not a numeric array "
                        f"(got {type(leaf).__name__})")
    return array


def _named_leaves(tree: Any) -> list[tuple[str, Any]]:
    """(name, leaf) for every leaf of `tree`, in jax's flattening order."""
    flat, _ = jtu.tree_flatten_with_path(tree)
    named = [(_leaf_name(path), leaf) for path, leaf in flat]
    seen: set[str] = set()
    for name, _ in named:
        if name in seen:
            raise ValueError(f"two leaves of a checkpoint pytree share the name {name!r}")
        seen.add(name)
    return named


def flatten_pytree(tree: Any) -> dict[str, np.ndarray]:
    """Any pytree of arrays as {'/'-joined path: numpy array} (typed PRNG keys as raw data)."""
    return {name: _to_numpy(leaf, name) for name, leaf in _named_leaves(tree)}


def unflatten_to_dicts(arrays: Mapping[str, np.ndarray], source: str = "checkpoint") -> dict:
    """Nested dicts from '/'-joined names (the inverse of flatten_pytree for dict pytrees)."""
    root: dict = {}
    for name, array in arrays.items():
        parts = name.split("/")
        node = root
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise CheckpointError(f"{source} is damaged (array {name!r} sits inside array "
                                      f"{part!r}); {_RESAVE_HINT}")
            node = child
        if parts[-1] in node:
            raise CheckpointError(f"{source} is damaged (array {name!r} is also a group of "
                                  f"arrays); {_RESAVE_HINT}")
        node[parts[-1]] = array
    return root


def _describe(shape: tuple, dtype: np.dtype) -> str:
    return f"shape {tuple(shape)} {np.dtype(dtype).name}"


def restore_like(template: Any, arrays: Mapping[str, np.ndarray], *,
                 source: str = "the checkpoint") -> Any:
    """`arrays` (named as by flatten_pytree) put back into the structure of `template`.

    Every leaf of the template must have an array of the same name, shape and dtype, and every
    array must have a leaf; else CheckpointError. Leaves come back as the template's leaf type:
    jax arrays, numpy arrays, python scalars or typed PRNG keys.
    """
    named = _named_leaves(template)
    treedef = jtu.tree_structure(template)
    wanted = {name for name, _ in named}
    hint = "pass a checkpoint written for the same model and network sizes"
    missing = [name for name, _ in named if name not in arrays]
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise CheckpointError(f"{source} has no array {missing[0]!r}{more} that the model "
                              f"needs; {hint}")
    extra = [name for name in arrays if name not in wanted]
    if extra:
        more = f" and {len(extra) - 1} more" if len(extra) > 1 else ""
        raise CheckpointError(f"{source} holds array {extra[0]!r}{more} that the model has no "
                              f"place for; {hint}")
    leaves = []
    for name, leaf in named:
        stored = arrays[name]
        leaves.append(_restore_leaf(leaf, stored, name, source, hint))
    return jtu.tree_unflatten(treedef, leaves)


def _restore_leaf(leaf: Any, stored: np.ndarray, name: str, source: str, hint: str) -> Any:
    if _is_prng_key(leaf):
        expected = np.asarray(jax.random.key_data(leaf))
    else:
        expected = np.asarray(leaf)
    exp_dtype = expected.dtype
    if (stored.dtype.kind == "V" and stored.dtype.names is None and exp_dtype.kind == "V"
            and exp_dtype.names is None and exp_dtype != stored.dtype
            and stored.dtype.itemsize == exp_dtype.itemsize):
        stored = stored.view(exp_dtype)  # bfloat16 and friends are written as raw bytes
    if stored.shape != expected.shape or stored.dtype != exp_dtype:
        have = _describe(stored.shape, stored.dtype)
        need = _describe(expected.shape, exp_dtype)
        raise CheckpointError(f"{source} holds {name!r} with {have} but the model needs {need}; "
                              f"{hint}")
    if _is_prng_key(leaf):
        return jax.random.wrap_key_data(stored, impl=jax.random.key_impl(leaf))
    if isinstance(leaf, jax.Array):
        return jax.device_put(stored)
    if isinstance(leaf, (bool, int, float, complex)):
        return type(leaf)(stored.item())
    if isinstance(leaf, np.generic):
        return stored[()]
    return stored


# ----------------------------------------------------------------------------------------------
# .npz files (zip archives of .npy arrays, no pickle)


def _write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    with atomic_output(path, "wb") as handle:
        with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_STORED) as archive:
            for name, array in arrays.items():
                with archive.open(name + ".npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asarray(array), allow_pickle=False)


def _read_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    damaged = f"{what} is damaged or truncated"
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    raise CheckpointError(f"{damaged} (unexpected member {info.filename!r}); "
                                          f"{_RESAVE_HINT}")
                with archive.open(info) as member:
                    array = np.lib.format.read_array(member, allow_pickle=False)
                arrays[info.filename[: -len(".npy")]] = array
    except CheckpointError:
        raise
    except ValueError as error:
        if "pickle" in str(error):
            raise CheckpointError(f"{what} holds Python objects, which mastl never loads; "
                                  f"{_RESAVE_HINT}") from None
        raise CheckpointError(f"{damaged} ({error}); {_RESAVE_HINT}") from None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError, RuntimeError) as error:
        if isinstance(error, PermissionError):
            raise CheckpointError(f"cannot read {what}: permission denied; make the file "
                                  "readable or pass another checkpoint") from None
        reason = str(error) or type(error).__name__
        raise CheckpointError(f"{damaged} ({reason}); {_RESAVE_HINT}") from None
    return arrays


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ----------------------------------------------------------------------------------------------
# Saving


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    if isinstance(value, (Path, os.PathLike)):
        return os.fspath(value)
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    raise TypeError(f"checkpoint metadata value {value!r} is not JSON-serializable")


def _prepare_directory(directory: Path) -> None:
    if directory.is_dir():
        return
    if directory.exists():
        raise CheckpointError(f"cannot write checkpoint {directory}: it is a file, not a "
                              "directory; remove it or choose another checkpoint path")
    parent = directory.parent if str(directory.parent) else Path(".")
    if not parent.is_dir():
        raise CheckpointError(f"cannot write checkpoint {directory}: folder {parent} does not "
                              "exist; create it first or choose another checkpoint path")
    try:
        directory.mkdir(exist_ok=True)
    except OSError as error:
        raise CheckpointError(f"cannot create checkpoint directory {directory} "
                              f"({error.strerror}); choose a folder you can write to") from None


def save_checkpoint(directory: str | Path, weights: Mapping, metadata: Mapping,
                    train_state: Any = None) -> None:
    """Write a checkpoint directory: weights.npz, train_state.npz (if given), metadata.json last.

    `weights` is a nested dict of arrays (lists/tuples inside are allowed, named by index);
    `metadata` must hold "kind" and may hold any JSON-serializable keys ("env", "network",
    "training", ...), except the reserved ones this function fills in. Overwrites an existing
    checkpoint in place; an interrupted overwrite is detected on load by the recorded hashes.
    """
    directory = Path(directory)
    if not isinstance(weights, Mapping):
        raise TypeError(f"checkpoint weights must be a nested dict, got {type(weights).__name__}")
    if not isinstance(metadata.get("kind"), str) or not metadata["kind"]:
        raise ValueError("checkpoint metadata needs a non-empty string 'kind'")
    reserved = [key for key in RESERVED_KEYS if key in metadata]
    if reserved:
        raise ValueError(f"checkpoint metadata key {reserved[0]!r} is reserved")
    weight_arrays = flatten_pytree(weights)
    state_arrays = None if train_state is None else flatten_pytree(train_state)
    record = {"format": FORMAT, "format_version": VERSION, "kind": metadata["kind"],
              "mastl_version": MASTL_VERSION}
    record.update({key: value for key, value in metadata.items() if key != "kind"})
    # Fail on unserializable metadata before touching any file.
    json.dumps(record, default=_json_default, allow_nan=False)

    _prepare_directory(directory)
    files = {}
    _write_npz(directory / WEIGHTS_FILE, weight_arrays)
    files[WEIGHTS_FILE] = {"sha256": _sha256(directory / WEIGHTS_FILE)}
    if state_arrays is not None:
        _write_npz(directory / TRAIN_STATE_FILE, state_arrays)
        files[TRAIN_STATE_FILE] = {"sha256": _sha256(directory / TRAIN_STATE_FILE)}
    record["files"] = files
    text = json.dumps(record, default=_json_default, allow_nan=False, indent=2) + "\n"
    with atomic_output(directory / METADATA_FILE, "w", encoding="utf-8") as handle:
        handle.write(text)
    if state_arrays is None:  # a stale one from an earlier save; metadata no longer lists it
        with contextlib.suppress(FileNotFoundError):
            os.unlink(directory / TRAIN_STATE_FILE)


# ----------------------------------------------------------------------------------------------
# Loading


def read_metadata(directory: str | Path) -> dict:
    """The checked metadata.json of a checkpoint directory (format and version verified)."""
    directory = Path(directory)
    if not directory.exists():
        raise CheckpointError(f"checkpoint directory {directory} does not exist; "
                              f"{_NOT_A_CHECKPOINT_HINT}")
    if not directory.is_dir():
        raise CheckpointError(f"{directory} is not a mastl checkpoint (it is a file, not a "
                              f"directory); {_NOT_A_CHECKPOINT_HINT}")
    path = directory / METADATA_FILE
    if not path.is_file():
        raise CheckpointError(f"{directory} is not a mastl checkpoint (no {METADATA_FILE}); "
                              f"{_NOT_A_CHECKPOINT_HINT}")
    try:
        text = path.read_text(encoding="utf-8")
    except PermissionError:
        raise CheckpointError(f"cannot read {path}: permission denied; make the file readable "
                              "or pass another checkpoint") from None
    except (OSError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path} is damaged ({error}); {_RESAVE_HINT}") from None
    try:
        record = json.loads(text)
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path} is damaged (not valid JSON: {error.msg} at line "
                              f"{error.lineno}); {_RESAVE_HINT}") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise CheckpointError(f"{directory} is not a mastl checkpoint ({METADATA_FILE} has no "
                              f"\"format\": \"{FORMAT}\"); {_NOT_A_CHECKPOINT_HINT}")
    version = record.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise CheckpointError(f"{path} is damaged (format_version {version!r} is not a "
                              f"positive integer); {_RESAVE_HINT}")
    if version > VERSION:
        raise CheckpointError(f"checkpoint {directory} was written by a newer mastl (format "
                              f"version {version}, this mastl reads up to {VERSION}); upgrade "
                              "mastl to load it")
    if not isinstance(record.get("kind"), str):
        raise CheckpointError(f"{path} is damaged (no \"kind\" string); {_RESAVE_HINT}")
    if not isinstance(record.get("files", {}), dict):
        raise CheckpointError(f"{path} is damaged (\"files\" is not an object); {_RESAVE_HINT}")
    return record


def _show(value: Any) -> str:
    if isinstance(value, str):
        return f"'{value}'"
    return json.dumps(value, sort_keys=True)


def _mismatch(expected: Any, actual: Any, key: str) -> tuple[str, Any, Any] | None:
    """The first (dotted key, actual, expected) where `actual` differs from `expected`."""
    if isinstance(expected, dict):
        if not isinstance(actual, dict):
            return key, actual, expected
        for sub, value in expected.items():
            if sub not in actual:
                return f"{key}.{sub}", _MISSING, value
            found = _mismatch(value, actual[sub], f"{key}.{sub}")
            if found:
                return found
        return None
    if _is_number(expected) and _is_number(actual):
        return None if expected == actual else (key, actual, expected)
    if type(expected) is not type(actual):
        return key, actual, expected
    return None if expected == actual else (key, actual, expected)


_MISSING = object()


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_expect(directory: Path, record: dict, expect: Mapping, noun: str,
                  target: str) -> None:
    normalized = json.loads(json.dumps(dict(expect), default=_json_default))
    for key, value in normalized.items():
        if key not in record:
            found = (key, _MISSING, value)
        else:
            found = _mismatch(value, record[key], key)
        if not found:
            continue
        name, actual, wanted = found
        if name == "env" and actual is not _MISSING:
            raise CheckpointError(f"checkpoint {directory} was trained for env {_show(actual)}, "
                                  f"not {_show(wanted)}; pass {target} for a {wanted} {noun}")
        if actual is _MISSING:
            raise CheckpointError(f"checkpoint {directory} records no {name} (expected "
                                  f"{_show(wanted)}); pass {target} for a {noun} with {name} "
                                  f"{_show(wanted)}")
        raise CheckpointError(f"checkpoint {directory} has {name} {_show(actual)}, not "
                              f"{_show(wanted)}; pass {target} for a {noun} with {name} "
                              f"{_show(wanted)}")


def _verified_npz(directory: Path, record: dict, filename: str) -> dict[str, np.ndarray]:
    path = directory / filename
    what = f"{path}"
    if not path.is_file():
        raise CheckpointError(f"checkpoint {directory} is incomplete (no {filename}); "
                              f"{_RESAVE_HINT}")
    expected = record.get("files", {}).get(filename, {})
    digest = expected.get("sha256") if isinstance(expected, dict) else None
    if digest is not None:
        try:
            actual = _sha256(path)
        except OSError as error:
            raise CheckpointError(f"cannot read {path} ({error.strerror}); make the file "
                                  "readable or pass another checkpoint") from None
        if actual != digest:
            raise CheckpointError(f"checkpoint {directory} is inconsistent ({filename} does not "
                                  f"match {METADATA_FILE}, e.g. after an interrupted save); "
                                  f"{_RESAVE_HINT}")
    return _read_npz(path, what)


def load_checkpoint(directory: str | Path, *, kind: str, expect: Mapping | None = None,
                    template: Any = None, option: str | None = None) -> tuple[Any, dict]:
    """(weights, metadata) of a checkpoint directory, refused unless it fits what is asked.

    `kind` must equal metadata["kind"]; every key of `expect` must equal metadata's (nested
    dicts are compared key by key: keys the checkpoint records beyond `expect` are ignored).
    With `template` the weights come back in its structure, shapes and dtypes checked; else as
    nested dicts of numpy arrays. `option` (e.g. "--controller-checkpoint") names, in error
    messages, where the user passes a different checkpoint.
    """
    directory = Path(directory)
    record = read_metadata(directory)
    noun = kind.split("/")[0] or "model"
    target = option or "a checkpoint directory"
    if record["kind"] != kind:
        raise CheckpointError(f"checkpoint {directory} holds a {record['kind']}, not a {kind}; "
                              f"pass {target} for a {kind}")
    if expect:
        _check_expect(directory, record, expect, noun, target)
    arrays = _verified_npz(directory, record, WEIGHTS_FILE)
    source = f"checkpoint {directory}"
    if template is not None:
        weights = restore_like(template, arrays, source=source)
    else:
        weights = unflatten_to_dicts(arrays, source=source)
    return weights, record


def load_train_state(directory: str | Path, template: Any) -> Any:
    """The training state saved with a checkpoint, in the structure of `template`; None if the
    checkpoint has none."""
    directory = Path(directory)
    record = read_metadata(directory)
    files = record.get("files", {})
    if TRAIN_STATE_FILE not in files:
        return None
    arrays = _verified_npz(directory, record, TRAIN_STATE_FILE)
    return restore_like(template, arrays, source=f"training state of checkpoint {directory}")
