"""DiPPeR noise-prediction network: config, parameters and pure forward functions."""

from dippest_jax.model.api import (
    encode_image,
    film_table,
    global_cond,
    init_params,
    make_global_cond,
    net_to_pixels,
    pixels_to_net,
    predict_noise,
    predict_noise_from_cond,
    predict_noise_from_film,
)
from dippest_jax.model.config import (
    EncoderConfig,
    LayoutConfig,
    ModelConfig,
    UNetConfig,
    default_config,
    make_config,
    tiny_config,
)

__all__ = [
    "EncoderConfig",
    "LayoutConfig",
    "ModelConfig",
    "UNetConfig",
    "default_config",
    "encode_image",
    "film_table",
    "global_cond",
    "init_params",
    "make_config",
    "make_global_cond",
    "net_to_pixels",
    "pixels_to_net",
    "predict_noise",
    "predict_noise_from_cond",
    "predict_noise_from_film",
    "tiny_config",
]
