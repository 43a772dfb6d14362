"""Pyramidal Lucas-Kanade point tracking in JAX (Bouguet's scheme, as OpenCV implements it).

Solves eq. (2) of the paper, I_x u + I_y v = -I_t, in the least-squares sense over a window
around each point, coarse to fine over an image pyramid, iterating Newton steps on each level.
Conventions follow ``cv2.calcOpticalFlowPyrLK`` so results agree with it: 5x5 Gaussian
``pyrDown`` levels with reflect-101 borders, Scharr derivatives (zero outside the level),
bilinear window sampling, the min-eigenvalue test on the normalised gradient matrix, the
squared-epsilon stopping rule, the oscillation damping and the mean-absolute-difference error.

Write-for-one: :func:`track_point` tracks one point; :func:`track` vmaps it over points.
Frames are grayscale float32 in [0, 255]; points are (x, y) pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.struct
import jax
import jax.numpy as jnp

_FLT_SCALE = 1.0 / (1 << 20)  # OpenCV's scale of the gradient matrix (raw Scharr units)
LK_LOOPS = ("while", "fixed")
LK_IMPLS = ("auto", "jax", "pallas")


@dataclass(frozen=True)
class LKConfig:
    win_size: int = 21
    max_level: int = 3
    max_iters: int = 30
    epsilon: float = 0.01
    min_eig_threshold: float = 1e-4
    max_error: float | None = None  # mark points lost whose window error exceeds this
    # How each level's Newton iterations run; the same result either way. "while": a while loop
    # that stops once every point being tracked has converged (fewest iterations; on a GPU each
    # iteration's stop test is a device-to-host copy); "fixed": always max_iters iterations, a
    # point's state frozen once it has converged (a loop of known trip count, no stop tests).
    loop: str = "while"

    def __post_init__(self):
        if self.loop not in LK_LOOPS:
            raise ValueError(f"loop: expected one of {LK_LOOPS}, got {self.loop!r}")
        if not isinstance(self.win_size, int) or not 3 <= self.win_size <= 63:
            raise ValueError(f"win_size: expected an int in [3, 63], got {self.win_size!r}")

    @property
    def pad(self) -> int:
        return self.win_size + 2

    @property
    def block(self) -> int:
        """The power-of-two tile a window is read in by the Pallas tracker."""
        return 1 << (self.win_size - 1).bit_length()

    @property
    def tail(self) -> int:
        """Extra zero rows and columns after each padded pyramid level, so that the Pallas
        tracker's ``block``-sized reads (one pixel further for the bilinear shift) of any point
        inside the level stay inside the buffer."""
        return max(self.block - self.pad, 0)


@flax.struct.dataclass
class Pyramid:
    """levels[L]: the level-L image, reflect-padded by ``pad``; dx / dy: its Scharr derivatives
    (raw, i.e. 32 x the gradient), zero-padded by ``pad``; then ``tail`` more zero rows and
    columns at the end (see :attr:`LKConfig.tail`); sizes[L] = (rows, cols) unpadded."""

    levels: tuple
    dx: tuple
    dy: tuple
    sizes: tuple = flax.struct.field(pytree_node=False)


_G5 = jnp.array([1.0, 4.0, 6.0, 4.0, 1.0], jnp.float32) / 16.0


def pyr_down(img: jax.Array) -> jax.Array:
    """[H, W] -> [(H + 1) // 2, (W + 1) // 2]: 5x5 Gaussian, reflect-101 border, even samples."""
    p = jnp.pad(img, 2, mode="reflect")
    h, w = img.shape
    rows = sum(_G5[i] * p[i : i + h, :] for i in range(5))
    sm = sum(_G5[i] * rows[:, i : i + w] for i in range(5))
    return sm[::2, ::2]


def scharr(img: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Raw 3x3 Scharr derivatives (reflect-101 border), as OpenCV's calcScharrDeriv."""
    p = jnp.pad(img, 1, mode="reflect")
    h, w = img.shape
    s = lambda dy, dx: p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    dx = 3 * (s(-1, 1) - s(-1, -1) + s(1, 1) - s(1, -1)) + 10 * (s(0, 1) - s(0, -1))
    dy = 3 * (s(1, -1) - s(-1, -1) + s(1, 1) - s(-1, 1)) + 10 * (s(1, 0) - s(-1, 0))
    return dx, dy


def build_pyramid(cfg: LKConfig, gray: jax.Array) -> Pyramid:
    """gray [H, W] float in [0, 255] -> Pyramid with levels 0..max_level."""
    img = gray.astype(jnp.float32)
    levels, dxs, dys, sizes = [], [], [], []
    for lvl in range(cfg.max_level + 1):
        if lvl:
            img = pyr_down(img)
        dx, dy = scharr(img)
        tail = ((0, cfg.tail), (0, cfg.tail))
        levels.append(jnp.pad(jnp.pad(img, cfg.pad, mode="reflect"), tail))
        dxs.append(jnp.pad(dx, ((cfg.pad, cfg.pad + cfg.tail),) * 2))
        dys.append(jnp.pad(dy, ((cfg.pad, cfg.pad + cfg.tail),) * 2))
        sizes.append(img.shape)
    return Pyramid(tuple(levels), tuple(dxs), tuple(dys), tuple(sizes))


def _window(padded, top_left, frac, win: int, pad: int):
    """Bilinear [win, win] window whose first sample is at ``top_left + frac`` (x, y)."""
    s = jax.lax.dynamic_slice(padded, (top_left[1] + pad, top_left[0] + pad), (win + 1, win + 1))
    a, b = frac[0], frac[1]
    return (
        (1 - a) * (1 - b) * s[:-1, :-1]
        + a * (1 - b) * s[:-1, 1:]
        + (1 - a) * b * s[1:, :-1]
        + a * b * s[1:, 1:]
    )


def _outside(ipt, size, win):
    rows, cols = size
    return (ipt[0] < -win) | (ipt[0] >= cols) | (ipt[1] < -win) | (ipt[1] >= rows)


def track_point(cfg: LKConfig, prev: Pyramid, nxt: Pyramid, point: jax.Array):
    """point [2] (x, y) in the previous frame -> (point [2] in the next frame, kept bool,
    error float: mean |J - I| over the final window, in intensity units)."""
    win, pad = cfg.win_size, cfg.pad
    half = (win - 1) * 0.5
    eps2 = cfg.epsilon**2
    guess = point / (1 << cfg.max_level)
    kept = jnp.array(True)
    err = jnp.array(0.0, jnp.float32)
    for lvl in range(cfg.max_level, -1, -1):
        size = prev.sizes[lvl]
        p_lvl = point / (1 << lvl) - half
        ip = jnp.floor(p_lvl).astype(jnp.int32)
        frac = p_lvl - ip
        bad = _outside(ip, size, win)
        iw = _window(prev.levels[lvl], ip, frac, win, pad) * 32.0
        ix = _window(prev.dx[lvl], ip, frac, win, pad)
        iy = _window(prev.dy[lvl], ip, frac, win, pad)
        a11 = jnp.sum(ix * ix) * _FLT_SCALE
        a12 = jnp.sum(ix * iy) * _FLT_SCALE
        a22 = jnp.sum(iy * iy) * _FLT_SCALE
        det = a11 * a22 - a12 * a12
        min_eig = (a22 + a11 - jnp.sqrt((a11 - a22) ** 2 + 4.0 * a12 * a12)) / (2.0 * win * win)
        bad = bad | (min_eig < cfg.min_eig_threshold) | (det < jnp.finfo(jnp.float32).eps)
        inv = 1.0 / jnp.where(bad, 1.0, det)
        nxt_img = nxt.levels[lvl]

        def body(
            c, a11=a11, a12=a12, a22=a22, inv=inv, iw=iw, ix=ix, iy=iy, nxt_img=nxt_img, size=size
        ):
            j, q, prev_delta, done, lost = c
            qn = q - half
            iq = jnp.floor(qn).astype(jnp.int32)
            out = _outside(iq, size, win)
            jw = _window(nxt_img, iq, qn - iq, win, pad) * 32.0
            diff = jw - iw
            b1 = jnp.sum(diff * ix) * _FLT_SCALE
            b2 = jnp.sum(diff * iy) * _FLT_SCALE
            delta = jnp.stack([(a12 * b2 - a22 * b1) * inv, (a12 * b1 - a11 * b2) * inv])
            q_new = q + delta
            converged = jnp.sum(delta * delta) <= eps2
            osc = (j > 0) & jnp.all(jnp.abs(delta + prev_delta) < 0.01)
            q_new = jnp.where(osc & ~converged, q_new - 0.5 * delta, q_new)
            q = jnp.where(out, q, q_new)
            return j + 1, q, delta, out | converged | osc, lost | out

        def cond(c):
            return (c[0] < cfg.max_iters) & ~c[3]

        init = (jnp.int32(0), guess, jnp.zeros(2), bad, jnp.array(False))
        if cfg.loop == "while":
            _, q, _, _, lost = jax.lax.while_loop(cond, body, init)
        else:  # the same iterations, each point's state frozen once its loop would have ended

            def frozen(_, c, body=body, cond=cond):
                nxt = body(c)
                go = cond(c)
                return jax.tree.map(lambda a, b: jnp.where(go, b, a), c, nxt)

            _, q, _, _, lost = jax.lax.fori_loop(0, cfg.max_iters, frozen, init)
        q = jnp.where(bad, guess, q)
        if lvl == 0:
            kept = ~(bad | lost)
            qn = q - half
            iq = jnp.floor(qn).astype(jnp.int32)
            jw = _window(nxt_img, iq, qn - iq, win, pad) * 32.0
            err = jnp.sum(jnp.abs(jw - iw)) / (32.0 * win * win)
            if cfg.max_error is not None:
                kept = kept & (err <= cfg.max_error)
            guess = q
        else:
            guess = q * 2.0
    return guess, kept, err


def resolve_impl(impl: str) -> str:
    """A tracker choice with "auto" resolved for the default backend ("pallas" on a GPU, where
    it measured faster, benchmarks.md; "jax" elsewhere: Pallas' interpreter is slow)."""
    if impl not in LK_IMPLS:
        raise ValueError(f"impl: expected one of {LK_IMPLS}, got {impl!r}")
    if impl == "auto":
        return "pallas" if jax.default_backend() == "gpu" else "jax"
    return impl


def track(cfg: LKConfig, prev: Pyramid, nxt: Pyramid, points: jax.Array, impl: str = "auto"):
    """points [N, 2] -> (points [N, 2], kept [N] bool, error [N]). ``impl`` (``ExecConfig.
    tracker``): "jax", :func:`track_point` vmapped over points in XLA (``cfg.loop`` picks its
    loop); "pallas", the whole track in one Pallas kernel, a program per point with its own
    while loop on the device (:mod:`dippest_jax.planning.lk_pallas`; the same result up to
    float summation order, ``cfg.loop`` ignored); "auto" (:func:`resolve_impl`)."""
    if resolve_impl(impl) == "pallas":
        from dippest_jax.planning import lk_pallas

        return lk_pallas.track(cfg, prev, nxt, points)
    return jax.vmap(lambda p: track_point(cfg, prev, nxt, p))(points.astype(jnp.float32))


def to_gray(frame) -> jax.Array:
    """[H, W, 3] uint8 RGB or [H, W] -> [H, W] float32 in [0, 255] (OpenCV's RGB2GRAY weights)."""
    f = jnp.asarray(frame, jnp.float32)
    if f.ndim == 3:
        f = f @ jnp.array([0.299, 0.587, 0.114], jnp.float32)
    return f


def track_frames(cfg: LKConfig, prev_gray, next_gray, points):
    """Convenience: build both pyramids and track ``points`` [N, 2] from one frame to the next."""
    return track(cfg, build_pyramid(cfg, prev_gray), build_pyramid(cfg, next_gray), points)


def track_opencv(cfg: LKConfig, prev_gray, next_gray, points):
    """The same interface backed by ``cv2.calcOpticalFlowPyrLK`` (host side, one stream):
    uint8-convertible [H, W] frames, points [N, 2] -> numpy (points, kept, error)."""
    import cv2
    import numpy as np

    prev8 = np.clip(np.asarray(prev_gray), 0, 255).astype(np.uint8)
    next8 = np.clip(np.asarray(next_gray), 0, 255).astype(np.uint8)
    pts = np.asarray(points, np.float32).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.max_iters, cfg.epsilon)
    q, st, err = cv2.calcOpticalFlowPyrLK(
        prev8,
        next8,
        pts,
        None,
        winSize=(cfg.win_size, cfg.win_size),
        maxLevel=cfg.max_level,
        criteria=crit,
        minEigThreshold=cfg.min_eig_threshold,
    )
    kept = st.ravel().astype(bool)
    err = err.ravel()
    if cfg.max_error is not None:
        kept &= err <= cfg.max_error
    return q.reshape(-1, 2), kept, err
