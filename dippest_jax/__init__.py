"""dippest-jax: DiPPeR / DiPPeST diffusion path planning in JAX."""
