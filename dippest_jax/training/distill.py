"""Progressive distillation of a DiPPeR checkpoint into a few-step student (Salimans & Ho 2022,
"Progressive Distillation for Fast Sampling of Diffusion Models", arXiv 2202.00512).

Each round halves the number of DDIM steps: the student (initialised from the teacher) learns
to land, in one DDIM step from a timestep of its S-step grid, where two DDIM steps of the
teacher (its 2S-step grid) land from the same noisy path. The grids are diffusers' "trailing"
spacing (or, with ``DistillConfig.grid_rho`` > 1, a power spacing denser near the clean end),
which nests (S's timesteps are every other one of 2S's), so the teacher's two steps
go t -> mid -> t', and the student's one step t -> t' (t' < 0: the end). The target is the clean
path x0~ that makes the student's deterministic DDIM step exact (the paper's Algorithm 2):

    x0~ = (x_t' - (sigma_t' / sigma_t) x_t) / (alpha_t' - (sigma_t' / sigma_t) alpha_t)

with alpha = sqrt(alpha-bar), sigma = sqrt(1 - alpha-bar) (at the end, alpha 1 and sigma 0, so
x0~ is the teacher's result). On a grid that starts below the schedule's last timestep
(``DistillConfig.grid_start``) the first step's x_t is the pure noise the sampler starts from,
so the student learns where the teacher's two steps take that noise. The loss is the squared
error between the student's clean-path estimate and x0~, weighted by max(SNR, 1) ("truncated
SNR", the paper's) or, with ``DistillConfig.weighting="snr"``, by SNR (for a noise-predicting
student, the squared error of its noise estimate).

What the student's network predicts is ``DistillConfig.prediction``: "v_prediction" (the
default, the paper's Sec. 4: v = alpha eps - sigma x0, clean path alpha x_t - sigma v) or
"epsilon" (DiPPeR's noise estimate, clean path (x_t - sigma eps) / alpha). At the noisiest
step of a few-step trailing grid (t = 99, alpha ~ 5e-4) the latter multiplies the network's
error by 1 / alpha ~ 2,000, where the first step of a 2-step student has to produce the whole
path; the former does not. The first round's teacher is the checkpoint (its recorded
``prediction_type``, "epsilon" for DiPPeR's); later rounds' teachers are the previous students.
The student's checkpoint records its ``prediction_type`` in ``metadata.schedule``, and the
sampler turns a v output into the noise estimate every step rule takes
(:func:`dippest_jax.diffusion.schedulers.eps_from_output`). Results on the shipped weights:
docs/speedups.md, "Distillation". A student samples with ``scheduler="ddim-trailing"`` (or
"ddim-rho<grid_rho>") and its step count, which its checkpoint records (``metadata.sampler``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dippest_jax.diffusion.schedulers import (
    NoiseSchedule,
    add_noise,
    eps_from_output,
    x0_from_v,
)
from dippest_jax.diffusion.solvers import ddim_trailing, get_solver, solver_state
from dippest_jax.io import checkpoint
from dippest_jax.model import (
    ModelConfig,
    encode_problem,
    local_features,
    pixels_to_net,
    predict_noise_from_cond,
)
from dippest_jax.training.data import make_problems
from dippest_jax.training.train import TrainConfig, bucket_data, make_batch

WEIGHTINGS = ("truncated_snr", "snr")
PREDICTIONS = ("v_prediction", "epsilon")


@dataclass(frozen=True)
class DistillConfig:
    teacher_steps: int = 16  # the first round's teacher (DDIM, trailing grid)
    student_steps: int = 2  # the last round's student; a power-of-two fraction of the above
    steps_per_round: int = 2000
    batch_size: int = 256
    lr: float = 1e-4
    ema_decay: float = 0.999
    grad_clip: float = 1.0
    n_train: int = 20000
    data_seed: int = 7  # not the held-out seed
    seed: int = 0
    log_every: int = 100
    weighting: str = "truncated_snr"  # or "snr": the loss in the noise estimate's terms
    # what the student's network predicts: "v_prediction" (v = alpha eps - sigma x0, the
    # paper's choice for students) or "epsilon" (the teacher's noise estimate, DiPPeR's)
    prediction: str = "v_prediction"
    # the grids' spacing: 1 = diffusers' "trailing" (the paper's even grids); rho > 1 = DDIM
    # on power_spacing(rho) (dippest_jax.diffusion.solvers), whose last step starts nearer the
    # clean path (2 steps, rho 3: timesteps 99 and 12, against 99 and 49; with grid_start 90
    # and rho 2: 90 and 22)
    grid_rho: float = 1.0
    # the grids' first timestep (0: the schedule's last, N - 1); below N - 1 the initial noise
    # is taken as x at it, as diffusers' leading grids do (power_spacing's start)
    grid_start: int = 0

    def __post_init__(self):
        if not (isinstance(self.grid_rho, int | float) and 1 <= self.grid_rho < float("inf")):
            raise ValueError(f"grid_rho: expected a number >= 1, got {self.grid_rho!r}")
        if not (isinstance(self.grid_start, int) and self.grid_start >= 0):
            raise ValueError(f"grid_start: expected a timestep >= 0 (0: the last), got "
                             f"{self.grid_start!r}")  # fmt: skip
        if self.prediction not in PREDICTIONS:
            raise ValueError(
                f"prediction: expected one of {', '.join(PREDICTIONS)}, got {self.prediction!r}"
            )
        if self.weighting not in WEIGHTINGS:
            raise ValueError(
                f"weighting: expected one of {', '.join(WEIGHTINGS)}, got {self.weighting!r}"
            )
        t, s = self.teacher_steps, self.student_steps
        if not (isinstance(t, int) and isinstance(s, int) and 1 <= s < t):
            raise ValueError(f"teacher_steps, student_steps: expected ints 1 <= {s} < {t}")
        r = t // s
        if t % s or r & (r - 1):
            raise ValueError(
                f"student_steps: expected teacher_steps / 2^k, got {s} for teacher_steps {t}"
            )

    @property
    def scheduler(self) -> str:
        """The student's step rule: "ddim-trailing", or "ddim-rho<grid_rho>[-t<grid_start>]"."""
        if self.grid_rho == 1 and not self.grid_start:
            return "ddim-trailing"
        return f"ddim-rho{self.grid_rho:g}" + (f"-t{self.grid_start}" if self.grid_start else "")

    def grid(self, num_train_timesteps: int, steps: int) -> np.ndarray:
        """The descending timesteps of a ``steps``-step grid (nested: ``grid(n, s)`` is every
        other one of ``grid(n, 2 s)``)."""
        return get_solver(self.scheduler).spacing(num_train_timesteps, steps)

    @property
    def rounds(self) -> tuple[int, ...]:
        """The students' step counts, round by round (teacher_steps / 2, / 4, ...)."""
        out, s = [], self.teacher_steps // 2
        while s >= self.student_steps:
            out.append(s)
            s //= 2
        return tuple(out)


def _alpha_sigma(acp, t):
    a = jnp.where(t >= 0, acp[jnp.maximum(t, 0)], 1.0)
    return jnp.sqrt(a), jnp.sqrt(1.0 - a)


def _ddim_to(x, eps, acp, t, t_to, clip: bool):
    """One deterministic DDIM step x_t -> x_{t_to} (t_to < 0: the end) from eps."""
    a_t, s_t = _alpha_sigma(acp, t)
    a_to, s_to = _alpha_sigma(acp, t_to)
    x0 = (x - s_t * eps) / a_t
    if clip:
        x0 = jnp.clip(x0, -1.0, 1.0)
    return a_to * x0 + s_to * eps


def _eps(cfg: ModelConfig, params, img, s, g, x, t):
    cond, local_map = encode_problem(cfg, params, img, s, g)
    local = None if local_map is None else local_features(cfg, local_map, x)
    return predict_noise_from_cond(cfg, params, x, t, cond, local)


def distill_loss(cfg, sched, ts_student, ts_teacher, student, teacher, img, s, g, path, key,
                 clip: bool = True, weighting: str = "truncated_snr",
                 teacher_pred: str = "epsilon", student_pred: str = "epsilon"):  # fmt: skip
    """The round's loss on one batch (module docstring). ts_student [S], ts_teacher [2S]: the
    two trailing grids, descending; path [B, T, 2] pixels; weighting: "truncated_snr" or
    "snr" (:data:`WEIGHTINGS`); teacher_pred, student_pred: what each network's output is
    ("epsilon" or "v_prediction", :data:`PREDICTIONS`)."""
    k_j, k_n = jax.random.split(key)
    b = path.shape[0]
    n = ts_student.shape[0]
    x0 = pixels_to_net(cfg, path)
    j = jax.random.randint(k_j, (b,), 0, n)
    t = ts_student[j]
    mid = ts_teacher[2 * j + 1]
    t_to = jnp.where(j + 1 < n, ts_student[jnp.minimum(j + 1, n - 1)], -1)
    noise = jax.random.normal(k_n, x0.shape)
    x_t = add_noise(sched, x0, noise, t)
    # a grid that starts below the schedule's last timestep takes the initial noise as x at its
    # first timestep (DistillConfig.grid_start): the first step learns from that, as it samples
    late = ts_student[0] < sched.alphas_cumprod.shape[0] - 1
    x_t = jnp.where(((j == 0) & late)[:, None, None], noise, x_t)
    s_net, g_net = pixels_to_net(cfg, s), pixels_to_net(cfg, g)
    acp = sched.alphas_cumprod
    col = lambda v: v[:, None, None]
    a_of = lambda tt: col(acp[tt])
    e1 = eps_from_output(teacher_pred, a_of(t), x_t, _eps(cfg, teacher, img, s_net, g_net, x_t, t))
    x_mid = _ddim_to(x_t, e1, acp, col(t), col(mid), clip)
    out2 = _eps(cfg, teacher, img, s_net, g_net, x_mid, mid)
    e2 = eps_from_output(teacher_pred, a_of(mid), x_mid, out2)
    x_tgt = jax.lax.stop_gradient(_ddim_to(x_mid, e2, acp, col(mid), col(t_to), clip))
    a_t, s_t = _alpha_sigma(acp, col(t))
    a_to, s_to = _alpha_sigma(acp, col(t_to))
    ratio = s_to / s_t
    target = (x_tgt - ratio * x_t) / (a_to - ratio * a_t)
    out_s = _eps(cfg, student, img, s_net, g_net, x_t, t)
    if student_pred == "v_prediction":
        x0_s = x0_from_v(a_of(t), x_t, out_s)
    else:
        x0_s = (x_t - s_t * out_s) / a_t
    return jnp.mean(loss_weight((a_t / s_t) ** 2, weighting) * (x0_s - target) ** 2)


def loss_weight(snr, weighting: str = "truncated_snr"):
    """The weight of the clean-path error at signal-to-noise ratio ``snr``: max(SNR, 1)
    ("truncated_snr") or SNR ("snr": the noise estimate's squared error)."""
    return snr if weighting == "snr" else jnp.maximum(snr, 1.0)


def _make_step(cfg, sched, tc: TrainConfig, dc: DistillConfig, ts_s, ts_t, opt, teacher_pred):
    @jax.jit
    def step(student, ema, opt_state, teacher, data, key):
        k_b, key = jax.random.split(key)
        img, s, g, path, _ = make_batch(tc, data, k_b)
        loss, grads = jax.value_and_grad(
            lambda p: distill_loss(
                cfg,
                sched,
                ts_s,
                ts_t,
                p,
                teacher,
                img,
                s,
                g,
                path,
                key,
                weighting=dc.weighting,
                teacher_pred=teacher_pred,
                student_pred=dc.prediction,
            )  # fmt: skip
        )(student)
        updates, opt_state = opt.update(grads, opt_state, student)
        student = optax.apply_updates(student, updates)
        ema = jax.tree.map(lambda e, p: dc.ema_decay * e + (1 - dc.ema_decay) * p, ema, student)
        return student, ema, opt_state, loss

    return step


def distill(teacher_dir, out_dir, dc: DistillConfig = DistillConfig(), problems=None,
            progress=print) -> dict:  # fmt: skip
    """Distil the checkpoint ``teacher_dir`` round by round (:attr:`DistillConfig.rounds`) and
    write the last student to ``out_dir`` (float16, metadata with the schedule, the sampler
    ``{"scheduler": dc.scheduler, "steps": S}`` and every round's losses). ``problems``:
    training problems (default: ``make_problems(dc.data_seed, dc.n_train)`` at the teacher's
    recorded map size and clearance). Returns the record written to ``distill.json``."""
    cfg, params = checkpoint.load(teacher_dir)
    cfg = cfg.replace(compute_dtype="float32")
    _, side = checkpoint.load_config(teacher_dir)
    meta = side.get("metadata", {})
    tc = TrainConfig.from_dict(meta["train_config"]) if "train_config" in meta else TrainConfig()
    tc = dataclasses.replace(tc, batch_size=dc.batch_size)
    sch = NoiseSchedule.from_record(meta.get("schedule", {}))
    n_train = sch.num_train_timesteps
    if problems is None:
        problems = make_problems(
            dc.data_seed, dc.n_train, clearance=tc.clearance, **tc.problem_kw()
        )
    buckets = {t: {k: jnp.asarray(v) for k, v in d.items()}
               for t, d in bucket_data(problems, tc.buckets, tc.path_stride).items()}  # fmt: skip
    sched = solver_state(ddim_trailing(), 1, n_train, sch.beta_schedule, sch.clip_sample)
    key = jax.random.key(dc.seed)
    teacher, record = params, {"config": dataclasses.asdict(dc), "rounds": []}
    teacher_pred = sch.prediction_type
    grids = {s: dc.grid(n_train, s) for s in (dc.teacher_steps, *dc.rounds)}  # checked early
    t0 = time.perf_counter()
    for s_steps in dc.rounds:
        ts_s, ts_t = jnp.asarray(grids[s_steps]), jnp.asarray(grids[2 * s_steps])
        opt = optax.chain(optax.clip_by_global_norm(dc.grad_clip), optax.adam(dc.lr))
        student, ema = teacher, teacher
        opt_state = opt.init(student)
        step = _make_step(cfg, sched, tc, dc, ts_s, ts_t, opt, teacher_pred)
        losses, log = [], []  # device scalars, read back only when logged
        order = sorted(buckets)
        for i in range(dc.steps_per_round):
            key, k = jax.random.split(key)
            data = buckets[order[i % len(order)]]
            student, ema, opt_state, loss = step(student, ema, opt_state, teacher, data, k)
            losses.append(loss)
            if (i + 1) % dc.log_every == 0 or i + 1 == dc.steps_per_round:
                m = float(np.mean(jax.device_get(losses[-dc.log_every :])))
                log.append({"step": i + 1, "loss": m})
                if progress:
                    progress(f"distil {2 * s_steps} -> {s_steps} steps: {i + 1}/"
                             f"{dc.steps_per_round} loss {m:.5f}")  # fmt: skip
        record["rounds"].append({"student_steps": s_steps, "log": log})
        teacher, teacher_pred = ema, dc.prediction
    record["wall_s"] = time.perf_counter() - t0
    record["devices"] = [d.device_kind for d in jax.devices()]
    out = Path(out_dir)
    checkpoint.save(
        out,
        cfg,
        jax.device_get(teacher),
        weights_dtype="float16",
        metadata={
            "train_config": meta.get("train_config", tc.to_dict()),
            "schedule": {
                **dataclasses.replace(sch, prediction_type=dc.prediction).to_record(),
                "horizon_buckets": list(tc.buckets),
            },
            "sampler": {"scheduler": dc.scheduler, "steps": dc.rounds[-1]},
            "distilled_from": str(teacher_dir),
            "distill": record,
            # the teacher's recommended guidance, if any (re-pick it for the student with
            # experiments/sweep_guidance.py --record)
            **({"guidance": meta["guidance"]} if "guidance" in meta else {}),
        },
    )
    (out / "distill.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


__all__ = ["PREDICTIONS", "WEIGHTINGS", "DistillConfig", "distill", "distill_loss", "loss_weight"]
