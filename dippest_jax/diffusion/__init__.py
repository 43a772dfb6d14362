"""Diffusion: the noise schedules and their reverse updates (``schedulers``), the denoising loop
(``sampler``) and obstacle-cost guidance (``guidance``). Imports the network layer only."""
