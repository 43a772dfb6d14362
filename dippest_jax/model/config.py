"""Static configuration of the DiPPeR noise-prediction network and its conditioning layout.

Everything here drives Python control flow and array shapes; nothing is traced. A checkpoint
stores a :class:`ModelConfig` as JSON beside its weights (see :mod:`dippest_jax.io.checkpoint`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

COND_PARTS = ("image", "start", "goal")
COORD_ORDERS = ("xy", "yx")
COORD_NORMS = ("pm1", "01")
DTYPES = ("float32", "bfloat16", "float16")
POOLS = ("avg", "flatten")
LOCAL_STRIDES = (1, 2, 4)
# local feature channels that carry the propagated fields (LocalConfig.propagate)
FIELD_FEATURES = 6
IMAGE_INPUTS = ("rgb", "floor")


@dataclass(frozen=True)
class EncoderConfig:
    """ResNet-18-style image encoder with GroupNorm(C // 16) in place of every BatchNorm.

    ``width`` is the stem width (64 = torchvision ResNet-18); the output feature has
    ``8 * width`` channels (512 for ResNet-18) after global average pooling.

    ``pool`` says how the last feature map becomes the feature vector: ``"avg"`` (the paper's
    and Diffusion Policy's global average pooling, which keeps what the map holds but not where)
    or ``"flatten"`` (this library's extension: the map is flattened, so the position of every
    feature survives, and projected by one Dense layer to ``pool_dim`` features; 0 = ``8 *
    width``). Converted torch checkpoints are always ``"avg"``.
    """

    width: int = 64
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    group_size: int = 16  # GroupNorm(num_groups = C // group_size)
    pool: str = "avg"
    pool_dim: int = 0

    @property
    def out_dim(self) -> int:
        if self.pool == "flatten" and self.pool_dim:
            return self.pool_dim
        return self.width * 2 ** (len(self.blocks) - 1)


@dataclass(frozen=True)
class LocalConfig:
    """Per-waypoint local map features, this library's extension of DiPPeR (after Lao Beyer &
    Karaman, arXiv 2409.17995): the encoder's stage outputs are fused top-down (FPN) into one
    ``channels``-deep feature map at ``stride`` of the network input, computed once per
    problem; at every denoising step it is bilinearly sampled at each noisy waypoint x_t and
    the samples are concatenated to x_t as extra U-Net input channels
    (``UNetConfig.local_dim``). The global FiLM conditioning is kept.

    ``endpoints``: the encoder also sees the start and the goal, as two Gaussian heatmaps of
    ``sigma`` px concatenated to the image channels, so its features can depend on where the
    path must go. ``fields``: a 1x1 head on the feature map predicts the (scaled) geodesic
    distance from the start and to the goal; :mod:`dippest_jax.training.train` supervises it with
    the exact fields (``TrainConfig.field_weight``); sampling discards it (compiled away under jit).

    ``propagate`` > 0: the distance fields are computed instead of predicted. A 1x1 head gives
    every cell of the feature map a positive cost of entering it from each of its 8 neighbours
    (so a wall thinner than a cell can be costly to cross), and ``propagate`` Bellman-Ford
    sweeps of an 8-connected wavefront from the start's and the goal's cells turn it into the
    two least-cost fields (:func:`dippest_jax.model.networks.wavefront`; a differentiable
    planner in the manner of Value Iteration Networks, Tamar et al., arXiv 1602.02867). The last
    ``FIELD_FEATURES`` = 6 of the ``channels`` then carry the two fields (clipped) and their
    unit gradients, so every waypoint reads how far it is from either end and which way the
    least-cost route runs, however long the route. ``fields`` then supervises the computed
    fields (at the feature map's cells). The sweeps must be at least the most cells any route
    crosses (the map's cells along the longest path).

    ``stride`` 1 (with ``propagate`` only): the stride-2 map resized to the network input's
    full resolution, the cost read from it and from two full-resolution convolutions of the
    input, and the wavefront run over every input pixel (4x the cells of stride 2, so twice
    the sweeps).
    """

    channels: int = 64
    stride: int = 2
    endpoints: bool = True
    fields: bool = True
    sigma: float = 2.0
    propagate: int = 0


@dataclass(frozen=True)
class UNetConfig:
    """Diffusion Policy's ConditionalUnet1D (FiLM-conditioned 1-D temporal U-Net)."""

    input_dim: int = 2
    global_cond_dim: int = 516
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 256
    cond_predict_scale: bool = True  # FiLM: True = scale and bias, False = bias only
    # extra input channels concatenated to x_t (the local map features, LocalConfig); the
    # output stays input_dim wide. 0 = the paper's network.
    local_dim: int = 0

    @property
    def downsample_factor(self) -> int:
        """Horizon T must be a multiple of this (one stride-2 conv per level but the last)."""
        return 2 ** (len(self.down_dims) - 1)


@dataclass(frozen=True)
class LayoutConfig:
    """How an (image, start, goal) problem becomes the network's conditioning ("DiPPeR layout").

    ``global_cond = concat(parts in cond_order)``; start, goal and the path share one frame:
    ``coord_order="xy"`` means x = column, y = row; ``coord_norm="pm1"`` maps pixel p of an axis
    with ``size`` pixels to ``n = 2 * p / (size - 1) - 1`` ("01": ``n = p / (size - 1)``).
    ``image_size`` is (height, width) of the network input.

    ``image_input`` says what the encoder sees of the image: ``"rgb"`` (the paper: the image
    itself) or ``"floor"`` (this library's extension: how far each pixel's luminance lies from
    the floor's, the floor being the mean luminance at the start and the goal pixels, which are
    free by definition; see :func:`dippest_jax.model.floor_relative`). A black-and-white map
    is its own floor-relative image, so a network trained on such maps reads colourised maps
    as it reads black-and-white ones, whatever their floor and obstacle colours.
    """

    image_size: tuple[int, int] = (100, 100)
    cond_order: tuple[str, ...] = COND_PARTS
    coord_order: str = "xy"
    coord_norm: str = "pm1"
    image_input: str = "rgb"


@dataclass(frozen=True)
class ModelConfig:
    """The whole network. ``encoder`` or ``unet`` may be None for a checkpoint holding one part."""

    encoder: EncoderConfig | None = field(default_factory=EncoderConfig)
    unet: UNetConfig | None = field(default_factory=UNetConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    compute_dtype: str = "float32"  # "bfloat16" for mixed precision; params stay float32
    local: LocalConfig | None = None  # per-waypoint local map features (None = the paper)

    def __post_init__(self):
        validate_config(self)

    def replace(self, **changes) -> ModelConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        def tup(sub: dict | None, kind):
            if sub is None:
                return None
            kw = {k: tuple(v) if isinstance(v, list) else v for k, v in sub.items()}
            names = {f.name for f in dataclasses.fields(kind)}
            unknown = set(kw) - names
            if unknown:
                raise ValueError(f"config: unknown {kind.__name__} field(s) {sorted(unknown)}")
            return kind(**kw)

        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"config: unknown ModelConfig field(s) {sorted(unknown)}")
        return cls(
            encoder=tup(d.get("encoder"), EncoderConfig),
            unet=tup(d.get("unet"), UNetConfig),
            layout=tup(d.get("layout", {}), LayoutConfig),
            compute_dtype=d.get("compute_dtype", "float32"),
            local=tup(d.get("local"), LocalConfig),
        )


def cond_dim(encoder: EncoderConfig | None, layout: LayoutConfig) -> int:
    """Length of ``global_cond`` implied by the encoder and the layout."""
    dims = {"image": encoder.out_dim if encoder else 0, "start": 2, "goal": 2}
    return sum(dims[p] for p in layout.cond_order)


def validate_config(cfg: ModelConfig) -> None:
    lay = cfg.layout
    if sorted(lay.cond_order) != sorted(set(lay.cond_order)) or not set(lay.cond_order) <= set(
        COND_PARTS
    ):
        raise ValueError(
            f"layout.cond_order: expected a permutation of {COND_PARTS}, got {lay.cond_order}"
        )
    if lay.coord_order not in COORD_ORDERS:
        raise ValueError(
            f"layout.coord_order: expected one of {COORD_ORDERS}, got {lay.coord_order!r}"
        )
    if lay.coord_norm not in COORD_NORMS:
        raise ValueError(
            f"layout.coord_norm: expected one of {COORD_NORMS}, got {lay.coord_norm!r}"
        )
    if lay.image_input not in IMAGE_INPUTS:
        raise ValueError(
            f"layout.image_input: expected one of {IMAGE_INPUTS}, got {lay.image_input!r}"
        )
    if len(lay.image_size) != 2 or min(lay.image_size) < 2:
        raise ValueError(f"layout.image_size: expected (height, width) >= 2, got {lay.image_size}")
    if cfg.compute_dtype not in DTYPES:
        raise ValueError(f"compute_dtype: expected one of {DTYPES}, got {cfg.compute_dtype!r}")
    if cfg.encoder is not None:
        e = cfg.encoder
        if e.pool not in POOLS:
            raise ValueError(f"encoder.pool: expected one of {POOLS}, got {e.pool!r}")
        if e.pool_dim < 0 or (e.pool_dim and e.pool != "flatten"):
            raise ValueError(
                f"encoder.pool_dim: expected 0, or a size > 0 with pool='flatten', got "
                f"{e.pool_dim} with pool={e.pool!r}"
            )
        for c in (e.width * 2**i for i in range(len(e.blocks))):
            if c % e.group_size:
                raise ValueError(
                    f"encoder.width: every stage width must be divisible by group_size="
                    f"{e.group_size} (GroupNorm(C // {e.group_size})), got width {e.width}"
                )
    if cfg.local is not None:
        loc = cfg.local
        if cfg.encoder is None:
            raise ValueError("local: local map features need an image encoder")
        if loc.stride not in LOCAL_STRIDES:
            raise ValueError(f"local.stride: expected one of {LOCAL_STRIDES}, got {loc.stride}")
        if loc.channels < 1 or loc.channels % cfg.encoder.group_size:
            raise ValueError(
                f"local.channels: expected a positive multiple of encoder.group_size="
                f"{cfg.encoder.group_size}, got {loc.channels}"
            )
        if not loc.sigma > 0:
            raise ValueError(f"local.sigma: expected > 0 px, got {loc.sigma}")
        if loc.stride == 1 and not loc.propagate:
            raise ValueError(
                "local.stride: 1 (a full-resolution map) needs local.propagate > 0, got "
                f"propagate={loc.propagate}"
            )
        if loc.propagate < 0 or (loc.propagate and loc.channels <= FIELD_FEATURES):
            raise ValueError(
                f"local.propagate: expected 0 or a positive sweep count with local.channels >"
                f" {FIELD_FEATURES}, got propagate={loc.propagate}, channels={loc.channels}"
            )
    if cfg.unet is not None:
        u = cfg.unet
        want = cfg.local.channels if cfg.local is not None else 0
        if u.local_dim != want:
            raise ValueError(
                f"unet.local_dim: expected {want} (local.channels, 0 without local features), "
                f"got {u.local_dim}"
            )
        if not u.down_dims:
            raise ValueError("unet.down_dims: expected at least one level")
        if any(d % u.n_groups for d in u.down_dims):
            raise ValueError(f"unet.down_dims: each must be divisible by n_groups={u.n_groups}")
        if u.kernel_size % 2 != 1:
            raise ValueError(f"unet.kernel_size: expected an odd size, got {u.kernel_size}")
        if u.step_embed_dim % 2 or u.step_embed_dim < 4:
            raise ValueError(
                f"unet.step_embed_dim: expected an even size >= 4, got {u.step_embed_dim}"
            )
        if cfg.encoder is not None and u.global_cond_dim != cond_dim(cfg.encoder, lay):
            raise ValueError(
                f"unet.global_cond_dim: layout {lay.cond_order} with encoder out_dim "
                f"{cfg.encoder.out_dim} needs {cond_dim(cfg.encoder, lay)}, got {u.global_cond_dim}"
            )


def make_config(
    width: int = 64,
    down_dims: tuple[int, ...] = (256, 512, 1024),
    kernel_size: int = 5,
    step_embed_dim: int = 256,
    cond_predict_scale: bool = True,
    n_groups: int = 8,
    blocks: tuple[int, ...] = (2, 2, 2, 2),
    layout: LayoutConfig | None = None,
    compute_dtype: str = "float32",
    pool: str = "avg",
    pool_dim: int = 0,
    local: LocalConfig | dict | None = None,
) -> ModelConfig:
    """A full model config with ``global_cond_dim`` derived from the encoder and layout, and
    ``unet.local_dim`` from ``local`` (a :class:`LocalConfig`, or a dict of its fields)."""
    layout = layout or LayoutConfig()
    if isinstance(local, dict):
        local = LocalConfig(**local)
    enc = EncoderConfig(width=width, blocks=tuple(blocks), pool=pool, pool_dim=pool_dim)
    unet = UNetConfig(
        global_cond_dim=cond_dim(enc, layout),
        down_dims=tuple(down_dims),
        kernel_size=kernel_size,
        n_groups=n_groups,
        step_embed_dim=step_embed_dim,
        cond_predict_scale=cond_predict_scale,
        local_dim=local.channels if local is not None else 0,
    )
    return ModelConfig(
        encoder=enc, unet=unet, layout=layout, compute_dtype=compute_dtype, local=local
    )


def default_config() -> ModelConfig:
    """The paper-size DiPPeR network: ResNet-18 (GroupNorm) + ConditionalUnet1D(256, 512, 1024)."""
    return make_config()


def tiny_config() -> ModelConfig:
    """A CPU-sized network for tests: width-16 encoder with one block a stage, two U-Net levels."""
    return make_config(
        width=16, blocks=(1, 1, 1, 1), down_dims=(16, 32), kernel_size=3, step_embed_dim=16
    )
