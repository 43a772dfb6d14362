"""dippest-jax: DiPPeR / DiPPeST diffusion path planning in JAX."""

from dippest_jax.planning.planner import Planner, PlanResult, load_planner

__all__ = ["PlanResult", "Planner", "load_planner"]
