"""Model checkpoints: ``params.msgpack`` (flax msgpack) beside ``config.json``.

The JSON sidecar holds the :class:`~dippest_jax.model.ModelConfig`, so a model is rebuilt from
the folder alone. Restoring checks the file against a template built by ``jax.eval_shape``:
any missing, unexpected or mis-shaped key raises ``ValueError`` naming it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import flax.serialization
import flax.traverse_util
import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax.model import ModelConfig, init_params

FORMAT = "dippest-jax/1"
CONFIG_FILE = "config.json"
PARAMS_FILE = "params.msgpack"
WEIGHT_DTYPES = ("float32", "float16", "bfloat16", "int8")
_Q, _S = "__int8__", "__scale__"  # an int8-stored kernel: {_Q: int8 array, _S: float32 scales}


def _quantize(x) -> dict | np.ndarray:
    """int8 storage of one array: kernels (ndim >= 2) symmetric per output channel (the last
    axis, flax's layout), scale = max |w| / 127 over the other axes; vectors (biases, norm
    affines) stay float16."""
    x = np.asarray(x, np.float32)
    if x.ndim < 2:
        return x.astype(np.float16)
    amax = np.max(np.abs(x.reshape(-1, x.shape[-1])), axis=0)
    scale = np.where(amax > 0, amax / 127.0, 1.0).astype(np.float32)
    return {_Q: np.clip(np.round(x / scale), -127, 127).astype(np.int8), _S: scale}


def _dequantize(tree):
    if isinstance(tree, dict):
        if set(tree) == {_Q, _S}:
            return np.asarray(tree[_Q], np.float32) * np.asarray(tree[_S], np.float32)
        return {k: _dequantize(v) for k, v in tree.items()}
    return tree


def save(
    directory,
    cfg: ModelConfig,
    params,
    weights_dtype: str = "float32",
    metadata: dict | None = None,
) -> Path:
    """Write ``directory/config.json`` and ``directory/params.msgpack``; returns the folder.

    ``weights_dtype="float16"`` halves the file; ``"int8"`` quarters it (kernels quantised per
    output channel, vectors in float16: see ``docs/eval_global.md`` for what that costs in
    planning success); :func:`load` restores float32.
    ``metadata`` (JSON-serialisable: training record, source file, ...) is kept in the sidecar.
    """
    if weights_dtype not in WEIGHT_DTYPES:
        raise ValueError(f"weights_dtype: expected one of {WEIGHT_DTYPES}, got {weights_dtype!r}")
    _check_tree("params", params, _shapes(template(cfg)))
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    if weights_dtype == "int8":
        cast = jax.tree.map(_quantize, params)
    else:
        cast = jax.tree.map(lambda x: np.asarray(jnp.asarray(x, weights_dtype)), params)
    (d / PARAMS_FILE).write_bytes(flax.serialization.msgpack_serialize(cast))
    sidecar = {
        "format": FORMAT,
        "model": cfg.to_dict(),
        "weights_dtype": weights_dtype,
        "metadata": metadata or {},
    }
    (d / CONFIG_FILE).write_text(json.dumps(sidecar, indent=2) + "\n")
    return d


def load_config(directory) -> tuple[ModelConfig, dict[str, Any]]:
    """(config, sidecar dict) of a checkpoint folder."""
    d = Path(directory)
    f = d / CONFIG_FILE
    if not d.is_dir():
        raise FileNotFoundError(f"checkpoint: folder {d} does not exist")
    if not f.is_file():
        raise FileNotFoundError(f"checkpoint: {f} is missing")
    try:
        side = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"checkpoint: {f} is not valid JSON ({e})") from e
    if side.get("format") != FORMAT:
        raise ValueError(f"checkpoint: {f} has format {side.get('format')!r}, expected {FORMAT!r}")
    return ModelConfig.from_dict(side["model"]), side


def update_metadata(directory, **fields) -> dict:
    """Set ``fields`` (JSON-serialisable) in a checkpoint's ``metadata``, leaving its weights and
    the rest of its sidecar as they are; returns the new metadata."""
    _, side = load_config(directory)
    side["metadata"] = {**side.get("metadata", {}), **fields}
    (Path(directory) / CONFIG_FILE).write_text(json.dumps(side, indent=2) + "\n")  # as save()
    return side["metadata"]


def rescaled_config(cfg: ModelConfig, image_size: int, propagate: int | None = None) -> ModelConfig:
    """``cfg`` (a map-reading network: ``cfg.local``) on ``image_size`` px images with
    ``propagate`` wavefront sweeps (None: ``cfg``'s). The weights fit both: the encoder is
    convolutional and average-pooled and the sweep count is no weight."""
    if cfg.local is None:
        raise ValueError("cfg: not a map-reading (LocalConfig) network; its input size is fixed")
    if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 16:
        raise ValueError(f"image_size: expected an int >= 16, got {image_size!r}")
    if propagate is not None and (
        isinstance(propagate, bool) or not isinstance(propagate, int) or propagate < 1
        or not cfg.local.propagate
    ):  # fmt: skip
        raise ValueError(
            f"propagate: expected a sweep count >= 1 for a network with propagated fields, got "
            f"{propagate!r} (the network's propagate: {cfg.local.propagate})"
        )
    local = cfg.local if propagate is None else dataclasses.replace(cfg.local, propagate=propagate)
    layout = dataclasses.replace(cfg.layout, image_size=(image_size, image_size))
    return cfg.replace(layout=layout, local=local)


def rescale(
    source, out, image_size: int, propagate: int | None = None, buckets=None
) -> tuple[ModelConfig, Path]:
    """Write to ``out`` a checkpoint of ``source``'s map-reading (``LocalConfig``) network that
    runs on ``image_size`` px images with ``propagate`` wavefront sweeps (default: the
    source's) and, if given, the horizon ``buckets``; returns (its config, its folder). The
    encoder is convolutional and average-pooled and the sweep count is no weight, so the
    weights are copied unchanged (in the source's dtype). The metadata keeps the source's
    (training record, schedule, recorded guidance) and records what changed under
    ``rescaled_from``."""
    cfg, params = load(source)
    _, side = load_config(source)
    if cfg.local is None:
        raise ValueError(f"source: {source} is not a map-reading (LocalConfig) network")
    if buckets is not None and (
        not buckets or any(isinstance(b, bool) or not isinstance(b, int) or b < 8 for b in buckets)
    ):
        raise ValueError(f"buckets: expected horizons (ints >= 8), got {buckets!r}")
    new = rescaled_config(cfg, image_size, propagate)
    meta = dict(side.get("metadata") or {})
    schedule = dict(meta.get("schedule") or {})
    meta["rescaled_from"] = {
        "checkpoint": str(source),
        "image_size": list(cfg.layout.image_size),
        "propagate": cfg.local.propagate,
        "horizon_buckets": schedule.get("horizon_buckets"),
    }
    if buckets is not None:
        meta["schedule"] = {**schedule, "horizon_buckets": [int(b) for b in buckets]}
    return new, save(out, new, params, side["weights_dtype"], metadata=meta)


def template(cfg: ModelConfig):
    """Shapes and dtypes of ``cfg``'s parameters, without allocating them."""
    return jax.eval_shape(lambda: init_params(cfg, jax.random.key(0)))


def _template_shapes(cfg: ModelConfig, cache_dir=None) -> dict:
    """{"a/b/c": shape} of ``cfg``'s parameters; with ``cache_dir``, kept there
    (:func:`dippest_jax.io.programs.cached_json`), so a later process skips tracing the
    network's ``init``."""

    make = lambda: _shapes(template(cfg))
    if cache_dir is None:
        return make()
    from dippest_jax.io.programs import cached_json

    return cached_json(cache_dir, "template", cfg, make)


def load(directory, cache_dir=None) -> tuple[ModelConfig, dict]:
    """(config, float32 params) from a checkpoint folder written by :func:`save`. ``cache_dir``:
    a folder in which the config's parameter shapes are kept between processes (the check of
    the file against them then needs no trace of the network)."""
    cfg, _ = load_config(directory)
    f = Path(directory) / PARAMS_FILE
    if not f.is_file():
        raise FileNotFoundError(f"checkpoint: {f} is missing")
    try:
        raw = flax.serialization.msgpack_restore(f.read_bytes())
    except Exception as e:  # msgpack raises several types on truncated or corrupt data
        raise ValueError(
            f"checkpoint: {f} is truncated or corrupt ({type(e).__name__}: {e})"
        ) from e
    raw = _dequantize(raw)
    _check_tree(str(f), raw, _template_shapes(cfg, cache_dir))
    # cast on the host and device_put: jnp.asarray compiles a small program per leaf shape
    params = jax.device_put(jax.tree.map(lambda x: np.asarray(x, np.float32), raw))
    return cfg, params


def _shapes(tree) -> dict:
    """{"a/b/c": shape} of a nested dict of arrays (or of ShapeDtypeStructs)."""
    return {k: list(v.shape) for k, v in flax.traverse_util.flatten_dict(tree, sep="/").items()}


def _check_tree(what: str, tree, want: dict) -> None:
    """``tree`` (nested dict of arrays) has exactly the keys and shapes of ``want``
    ({"a/b/c": shape})."""
    if not isinstance(tree, dict):
        raise ValueError(f"{what}: expected a nested dict of arrays, got {type(tree).__name__}")
    got = flax.traverse_util.flatten_dict(tree, sep="/")
    missing = sorted(set(want) - set(got))
    unexpected = sorted(set(got) - set(want))
    if missing:
        raise ValueError(
            f"{what}: missing key(s) {missing[:5]}{' ...' if len(missing) > 5 else ''}"
        )
    if unexpected:
        raise ValueError(
            f"{what}: unexpected key(s) {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}"
        )
    for k, v in want.items():
        if tuple(np.shape(got[k])) != tuple(v):
            raise ValueError(f"{what}: key {k} has shape {np.shape(got[k])}, expected {tuple(v)}")
