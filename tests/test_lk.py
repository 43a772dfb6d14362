"""Pyramidal Lucas-Kanade against ground truth motion and against OpenCV."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.planning.lk import (
    LKConfig,
    build_pyramid,
    pyr_down,
    scharr,
    track,
    track_frames,
    track_opencv,
    track_point,
)

CFG = LKConfig()


def textured(seed, h=120, w=160):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.float32), (0, 0), 1.8)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def motions(w, h):
    c = (w / 2, h / 2)
    return {
        "shift": np.float32([[1, 0, 2.7], [0, 1, -1.4]]),
        "rotate": cv2.getRotationMatrix2D(c, 3.0, 1.0).astype(np.float32),
        "scale": cv2.getRotationMatrix2D(c, 0.0, 1.04).astype(np.float32),
    }


# rotation and scale: the same checks at more motions (run with --slow)
MORE_MOTIONS = [pytest.param(m, marks=pytest.mark.slow) for m in ("rotate", "scale")]


@pytest.mark.parametrize("motion", ["shift", *MORE_MOTIONS])
def test_accuracy_against_ground_truth_and_opencv(motion):
    base = textured(1)
    h, w = base.shape
    m = motions(w, h)[motion]
    nxt = cv2.warpAffine(base, m, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT101)
    pts = cv2.goodFeaturesToTrack(base, 80, 0.01, 6).reshape(-1, 2).astype(np.float32)
    gt = pts @ m[:, :2].T + m[:, 2]
    q, kept, err = (
        np.asarray(a)
        for a in track_frames(
            CFG, jnp.asarray(base, jnp.float32), jnp.asarray(nxt, jnp.float32), pts
        )
    )
    cq, ckept, cerr = track_opencv(CFG, base, nxt, pts)
    inside = np.all((gt > 12) & (gt < np.array([w, h]) - 12), axis=1)
    ours = kept & inside
    assert kept[inside].mean() > 0.9
    assert np.median(np.linalg.norm(q - gt, axis=1)[ours]) <= 0.3
    both = kept & ckept
    close = np.linalg.norm(q - cq, axis=1)[both] <= 0.5
    assert close.mean() >= 0.95
    assert (kept == ckept).mean() >= 0.95
    np.testing.assert_allclose(err[both], cerr[both], atol=0.05)


def test_point_leaving_the_frame_is_lost():
    base = textured(2)
    h, w = base.shape
    shift = np.float32([[1, 0, 16.0], [0, 1, 0.0]])
    nxt = cv2.warpAffine(base, shift, (w, h), borderMode=cv2.BORDER_CONSTANT)
    # OpenCV's rule: lost once the window's top-left corner leaves the level (> half a window out)
    pts = np.float32([[w - 2.0, 60.0], [40.0, 60.0]])
    q, kept, _ = track_frames(
        CFG, jnp.asarray(base, jnp.float32), jnp.asarray(nxt, jnp.float32), pts
    )
    assert not bool(kept[0]) and bool(kept[1])
    np.testing.assert_allclose(np.asarray(q[1]), [56.0, 60.0], atol=0.3)
    cq, ckept, _ = track_opencv(CFG, base, nxt, pts)
    np.testing.assert_array_equal(np.asarray(kept), ckept)


def test_flat_window_fails_min_eigenvalue():
    flat = np.full((80, 80), 128, np.float32)
    _, kept, _ = track_frames(CFG, jnp.asarray(flat), jnp.asarray(flat), np.float32([[40, 40]]))
    assert not bool(kept[0])


def test_batched_equals_single_point():
    base, nxt = textured(3), textured(3)
    nxt = cv2.warpAffine(nxt, np.float32([[1, 0, 1.3], [0, 1, 0.6]]), nxt.shape[::-1])
    pp, pn = (
        build_pyramid(CFG, jnp.asarray(base, jnp.float32)),
        build_pyramid(CFG, jnp.asarray(nxt, jnp.float32)),
    )
    pts = jnp.asarray(np.random.default_rng(0).uniform(20, 100, (6, 2)), jnp.float32)
    q, kept, err = track(CFG, pp, pn, pts)
    for i in range(6):
        qi, ki, ei = track_point(CFG, pp, pn, pts[i])
        np.testing.assert_allclose(np.asarray(q[i]), np.asarray(qi), atol=1e-5)
        assert bool(kept[i]) == bool(ki)


def test_pyramid_and_derivatives_match_opencv():
    img = textured(4, 61, 83).astype(np.float32)
    down = np.asarray(pyr_down(jnp.asarray(img)))
    ref = cv2.pyrDown(img)
    assert down.shape == ref.shape == (31, 42)
    np.testing.assert_allclose(down, ref, atol=1e-3)
    dx, dy = (np.asarray(a) for a in scharr(jnp.asarray(img)))
    rdx = cv2.Scharr(img, cv2.CV_32F, 1, 0, borderType=cv2.BORDER_REFLECT101)
    rdy = cv2.Scharr(img, cv2.CV_32F, 0, 1, borderType=cv2.BORDER_REFLECT101)
    np.testing.assert_allclose(dx, rdx, atol=1e-2)
    np.testing.assert_allclose(dy, rdy, atol=1e-2)


def test_jit_and_vmap_over_environments():
    base = textured(5)
    frames = np.stack([base, np.roll(base, 1, axis=1)]).astype(np.float32)
    pts = np.float32([[[50, 50], [80, 60]], [[60, 40], [90, 70]]])

    @jax.jit
    def many(prev, nxt, p):
        return jax.vmap(lambda a, b, c: track_frames(CFG, a, b, c))(prev, nxt, p)

    q, kept, _ = many(frames, frames[::-1], pts)
    for e in range(2):
        qe, ke, _ = track_frames(CFG, frames[e], frames[::-1][e], pts[e])
        np.testing.assert_allclose(np.asarray(q[e]), np.asarray(qe), atol=1e-4)


@pytest.mark.slow  # an internal form of the tracker's loop
def test_fixed_trip_loop_equals_while_loop():
    base = textured(3)
    h, w = base.shape
    nxt = cv2.warpAffine(base, motions(w, h)["rotate"], (w, h), flags=cv2.INTER_CUBIC)
    pts = cv2.goodFeaturesToTrack(base, 40, 0.01, 6).reshape(-1, 2).astype(np.float32)
    pts = np.concatenate([pts, [[w - 2.0, h / 2], [5.0, 5.0]]]).astype(np.float32)  # edge cases
    a, b = jnp.asarray(base, jnp.float32), jnp.asarray(nxt, jnp.float32)
    res_while = track_frames(CFG, a, b, pts)
    res_fixed = track_frames(LKConfig(loop="fixed"), a, b, pts)
    for x, y in zip(res_while, res_fixed, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(ValueError, match="loop"):
        LKConfig(loop="unrolled")


@pytest.mark.parametrize("motion", ["shift", *MORE_MOTIONS])
def test_pallas_kernel_equals_xla_tracker(motion):
    """track(impl="pallas") (Pallas' interpreter here) gives track()'s result: the same kept
    flags, points and errors up to float summation order, for points inside, at the edge of and
    outside the frame, and under vmap over environments."""
    base = textured(1)
    h, w = base.shape
    nxt = cv2.warpAffine(base, motions(w, h)[motion], (w, h), flags=cv2.INTER_CUBIC)
    pts = cv2.goodFeaturesToTrack(base, 40, 0.01, 6).reshape(-1, 2).astype(np.float32)
    edge = [[w - 2.0, 60.0], [5.0, 5.0], [-30.0, 5.0], [w + 40.0, h + 40.0]]
    pts = np.concatenate([pts, edge]).astype(np.float32)
    pp, pn = (build_pyramid(CFG, jnp.asarray(a, jnp.float32)) for a in (base, nxt))
    ref = [np.asarray(a) for a in track(CFG, pp, pn, pts)]
    got = [
        np.asarray(a) for a in jax.jit(lambda a, b, p: track(CFG, a, b, p, "pallas"))(pp, pn, pts)
    ]
    np.testing.assert_array_equal(got[1], ref[1])
    assert ref[1].mean() >= 0.8 and not ref[1][-2:].any()
    np.testing.assert_allclose(got[0][ref[1]], ref[0][ref[1]], atol=1e-3)
    np.testing.assert_allclose(got[2][ref[1]], ref[2][ref[1]], atol=1e-3)
    if motion == "shift":  # vmapped over two environments (the kernel's grid gains an axis)
        pyrs = jax.tree.map(lambda a, b: jnp.stack([a, b]), pp, pn)
        few = jnp.stack([pts[:6], pts[-6:]])
        many = lambda impl: jax.vmap(lambda p, q: track(CFG, p, pn, q, impl))(pyrs, few)
        r2, g2 = jax.jit(lambda: many("jax"))(), jax.jit(lambda: many("pallas"))()
        np.testing.assert_array_equal(np.asarray(g2[1]), np.asarray(r2[1]))
        k = np.asarray(r2[1])
        np.testing.assert_allclose(np.asarray(g2[0])[k], np.asarray(r2[0])[k], atol=1e-2)
    with pytest.raises(ValueError, match="build the pyramid with this LKConfig"):
        track(LKConfig(win_size=15), pp, pn, pts, "pallas")
    with pytest.raises(ValueError, match="impl"):
        track(CFG, pp, pn, pts, "cuda")
    with pytest.raises(ValueError, match="win_size"):
        LKConfig(win_size=64)
