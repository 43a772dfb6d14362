"""Convert a torch DiPPeR / Diffusion Policy checkpoint to (ModelConfig, params).

Accepted inputs (``torch.load``-able files):

* a flat state_dict with ``vision_encoder.*`` and/or ``noise_pred_net.*`` keys (the
  Diffusion Policy ``nn.ModuleDict`` layout), optionally under a common prefix (``nets.``);
* a bare ``ConditionalUnet1D`` or bare ResNet state_dict (one part alone);
* a dict with ``state_dict``, or a Diffusion Policy workspace payload
  (``state_dicts`` -> ``ema_model``, else ``model``).

Tensors may be float32, float16 or bfloat16 (upcast to float32). Every dimension is inferred from
tensor shapes; what shapes cannot tell (U-Net ``n_groups``, the encoder's GroupNorm group size and
the conditioning layout) comes from keyword overrides, defaulting to the DiPPeR layout. Any
missing, unexpected or mis-shaped key raises ``ValueError`` naming the key.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path

import flax.traverse_util
import jax
import numpy as np

from dippest_jax.model import EncoderConfig, LayoutConfig, ModelConfig, UNetConfig, init_params

ENC, UNET = "vision_encoder", "noise_pred_net"
_LAYOUT_FIELDS = {f.name for f in dataclasses.fields(LayoutConfig)}
_OTHER_OVERRIDES = {"n_groups", "group_size", "compute_dtype"}


def from_torch(path, allow_pickle: bool = False, **layout_overrides) -> tuple[ModelConfig, dict]:
    """Read a torch checkpoint file -> (cfg, float32 params).

    ``layout_overrides``: any :class:`LayoutConfig` field (``image_size``, ``cond_order``,
    ``coord_order``, ``coord_norm``), ``n_groups`` (U-Net GroupNorm groups, default 8),
    ``group_size`` (encoder GroupNorm is C // group_size, default 16), ``compute_dtype``.
    ``allow_pickle=True`` lets torch unpickle arbitrary objects (needed for Diffusion Policy
    workspace payloads, which pickle their hydra config); only use it on files you trust.
    """
    import torch  # optional dependency, only needed here

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"path: {p} does not exist")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=not allow_pickle)
    except Exception as e:
        hint = "" if allow_pickle else " (pass allow_pickle=True for a workspace payload you trust)"
        raise ValueError(f"path: torch could not load {p}: {e}{hint}") from e
    if isinstance(obj, torch.nn.Module):
        obj = obj.state_dict()
    state = {k: _to_numpy(v) for k, v in _extract_state_dict(obj).items()}
    return from_state_dict(state, **layout_overrides)


def _to_numpy(v) -> np.ndarray:
    import torch

    if not isinstance(v, torch.Tensor):
        raise ValueError(f"state_dict: expected tensors, got {type(v).__name__}")
    return v.detach().to(dtype=torch.float32).cpu().numpy()


def _extract_state_dict(obj) -> Mapping:
    if not isinstance(obj, Mapping):
        raise ValueError(f"checkpoint: expected a dict or state_dict, got {type(obj).__name__}")
    if "state_dicts" in obj:
        sds = obj["state_dicts"]
        for name in ("ema_model", "model"):
            if name in sds:
                return sds[name]
        raise ValueError("checkpoint: 'state_dicts' holds neither 'ema_model' nor 'model'")
    if "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        return obj["state_dict"]
    return obj


def _split_parts(state: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """{'vision_encoder': {...}, 'noise_pred_net': {...}} with the prefixes stripped."""
    parts: dict[str, dict[str, np.ndarray]] = {}
    prefixes = set()
    for k, v in state.items():
        m = re.match(rf"^(.*?)({ENC}|{UNET})\.(.+)$", k)
        if m:
            prefixes.add(m.group(1))
            parts.setdefault(m.group(2), {})[m.group(3)] = v
    if parts:
        stray = [k for k in state if not re.match(rf"^(.*?)({ENC}|{UNET})\.", k)]
        if stray:
            raise ValueError(f"state_dict: unexpected key {stray[0]!r} (outside {ENC}/{UNET})")
        if len(prefixes) > 1:
            raise ValueError(f"state_dict: keys carry several prefixes {sorted(prefixes)}")
        return parts
    if "diffusion_step_encoder.1.weight" in state:
        return {UNET: dict(state)}
    if "conv1.weight" in state:
        return {ENC: dict(state)}
    first = next(iter(state), None)
    raise ValueError(
        f"state_dict: found no {ENC}.* / {UNET}.* keys, nor a bare U-Net or ResNet "
        f"(first key: {first!r})"
    )


def _need(sd: Mapping, part: str, key: str) -> np.ndarray:
    if key not in sd:
        raise ValueError(f"state_dict: missing key {part}.{key}")
    return sd[key]


def infer_config(state: Mapping[str, np.ndarray], **overrides) -> ModelConfig:
    """The ModelConfig whose parameters have the shapes of ``state`` (flat torch keys)."""
    bad = set(overrides) - _LAYOUT_FIELDS - _OTHER_OVERRIDES
    if bad:
        raise ValueError(
            f"layout_overrides: unknown {sorted(bad)}; "
            f"expected {sorted(_LAYOUT_FIELDS | _OTHER_OVERRIDES)}"
        )
    lay_kw = {
        k: tuple(v) if isinstance(v, list) else v
        for k, v in overrides.items()
        if k in _LAYOUT_FIELDS
    }
    layout = LayoutConfig(**lay_kw)
    parts = _split_parts(state)
    enc = unet = None
    if ENC in parts:
        sd = parts[ENC]
        width = _need(sd, ENC, "conv1.weight").shape[0]
        blocks = []
        while any(k.startswith(f"layer{len(blocks) + 1}.") for k in sd):
            i = len(blocks) + 1
            blocks.append(sum(1 for j in range(64) if f"layer{i}.{j}.conv1.weight" in sd))
        if not blocks:
            raise ValueError(f"state_dict: missing key {ENC}.layer1.0.conv1.weight")
        enc = EncoderConfig(
            width=width, blocks=tuple(blocks), group_size=overrides.get("group_size", 16)
        )
    if UNET in parts:
        sd = parts[UNET]
        d = _need(sd, UNET, "diffusion_step_encoder.1.weight").shape[1]
        dims = []
        while f"down_modules.{len(dims)}.0.blocks.0.block.0.weight" in sd:
            dims.append(sd[f"down_modules.{len(dims)}.0.blocks.0.block.0.weight"].shape[0])
        if not dims:
            raise ValueError(
                f"state_dict: missing key {UNET}.down_modules.0.0.blocks.0.block.0.weight"
            )
        w0 = sd["down_modules.0.0.blocks.0.block.0.weight"]
        cond_w = _need(sd, UNET, "down_modules.0.0.cond_encoder.1.weight")
        unet = UNetConfig(
            input_dim=w0.shape[1],
            global_cond_dim=cond_w.shape[1] - d,
            down_dims=tuple(dims),
            kernel_size=w0.shape[2],
            n_groups=overrides.get("n_groups", 8),
            step_embed_dim=d,
            cond_predict_scale=cond_w.shape[0] == 2 * dims[0],
        )
    try:
        return ModelConfig(
            encoder=enc,
            unet=unet,
            layout=layout,
            compute_dtype=overrides.get("compute_dtype", "float32"),
        )
    except ValueError as e:
        raise ValueError(f"state_dict: inferred shapes do not fit the layout: {e}") from e


def _leaf(name: str) -> str:
    return {"kernel": "weight", "scale": "weight", "bias": "bias"}[name]


def _resblock_key(rest: tuple[str, ...]) -> str:
    head = rest[0]
    if head.startswith("block"):
        sub = {"conv": 0, "norm": 1}[rest[1]]
        return f"blocks.{head[5:]}.block.{sub}.{_leaf(rest[2])}"
    if head == "cond":
        return f"cond_encoder.1.{_leaf(rest[1])}"
    if head == "residual":
        return f"residual_conv.{_leaf(rest[1])}"
    raise KeyError(rest)


def torch_key(path: tuple[str, ...]) -> str:
    """Flax parameter path -> the torch state_dict key of the same tensor."""
    part, mod, rest = path[0], path[1], path[2:]
    if part == "encoder":
        if mod in ("conv1", "bn1"):
            return f"{ENC}.{mod}.{_leaf(rest[0])}"
        i, j = re.fullmatch(r"layer(\d+)_(\d+)", mod).groups()
        sub = {"downsample_conv": "downsample.0", "downsample_bn": "downsample.1"}.get(
            rest[0], rest[0]
        )
        return f"{ENC}.layer{i}.{j}.{sub}.{_leaf(rest[1])}"
    if mod in ("step_fc1", "step_fc2"):
        return f"{UNET}.diffusion_step_encoder.{1 if mod == 'step_fc1' else 3}.{_leaf(rest[0])}"
    if mod == "final_block":
        return f"{UNET}.final_conv.0.block.{ {'conv': 0, 'norm': 1}[rest[0]] }.{_leaf(rest[1])}"
    if mod == "final_conv":
        return f"{UNET}.final_conv.1.{_leaf(rest[0])}"
    m = re.fullmatch(r"(down|up)(\d+)_(res(\d)|downsample|upsample)", mod)
    if m:
        coll = f"{m.group(1)}_modules.{m.group(2)}"
        if m.group(4) is not None:
            return f"{UNET}.{coll}.{m.group(4)}.{_resblock_key(rest)}"
        return f"{UNET}.{coll}.2.conv.{_leaf(rest[0])}"
    m = re.fullmatch(r"mid(\d)", mod)
    if m:
        return f"{UNET}.mid_modules.{m.group(1)}.{_resblock_key(rest)}"
    raise KeyError(path)


def _to_flax_layout(path: tuple[str, ...], t: np.ndarray) -> np.ndarray:
    if path[-1] != "kernel":
        return t
    if t.ndim == 2:  # Linear (out, in) -> Dense (in, out)
        return t.T
    if t.ndim == 4:  # Conv2d (O, I, H, W) -> (H, W, I, O)
        return t.transpose(2, 3, 1, 0)
    if path[-2].endswith("upsample"):  # ConvTranspose1d (I, O, K) -> (K, I, O)
        return t.transpose(2, 0, 1)
    return t.transpose(2, 1, 0)  # Conv1d (O, I, K) -> (K, I, O)


def _to_torch_layout(path: tuple[str, ...], a: np.ndarray) -> np.ndarray:
    if path[-1] != "kernel":
        return a
    if a.ndim == 2:
        return a.T
    if a.ndim == 4:
        return a.transpose(3, 2, 0, 1)
    if path[-2].endswith("upsample"):
        return a.transpose(1, 2, 0)
    return a.transpose(2, 1, 0)


def to_state_dict(params) -> dict[str, np.ndarray]:
    """params -> flat {torch key: float32 array} in the ModuleDict layout (the inverse of
    :func:`from_state_dict`; load it with ``torch.nn.Module.load_state_dict(strict=True)``)."""
    flat = flax.traverse_util.flatten_dict(params)
    return {
        torch_key(p): np.ascontiguousarray(_to_torch_layout(p, np.asarray(v, np.float32)))
        for p, v in flat.items()
    }


def from_state_dict(state: Mapping[str, np.ndarray], **overrides) -> tuple[ModelConfig, dict]:
    """Flat {torch key: float32 array} -> (cfg, params); strict about every key and shape."""
    cfg = infer_config(state, **overrides)
    parts = _split_parts(state)
    flat_torch = {f"{p}.{k}": v for p, sd in parts.items() for k, v in sd.items()}
    tmpl = jax.eval_shape(lambda: init_params(cfg, jax.random.key(0)))
    flat = flax.traverse_util.flatten_dict(tmpl)
    out, used = {}, set()
    for path, leaf in flat.items():
        key = torch_key(path)
        if key not in flat_torch:
            raise ValueError(f"state_dict: missing key {key}")
        arr = _to_flax_layout(path, np.asarray(flat_torch[key], np.float32))
        if arr.shape != leaf.shape:
            raise ValueError(
                f"state_dict: key {key} has shape {flat_torch[key].shape}, which maps to "
                f"{arr.shape}; expected {leaf.shape}"
            )
        out[path] = arr
        used.add(key)
    unexpected = sorted(set(flat_torch) - used)
    if unexpected:
        raise ValueError(
            f"state_dict: unexpected key {unexpected[0]}"
            + (f" (and {len(unexpected) - 1} more)" if len(unexpected) > 1 else "")
        )
    params = jax.tree.map(np.asarray, flax.traverse_util.unflatten_dict(out))
    return cfg, params
