"""Training data: random maps, exact shortest paths, label-exact augmentation."""

from dippest_jax.training.data.dataset import augment, make_problems
from dippest_jax.training.data.maps import FAMILIES, make_map, to_rgb

__all__ = ["FAMILIES", "augment", "make_map", "make_problems", "to_rgb"]
