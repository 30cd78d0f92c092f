"""Reference-patch refinement (tagvio.frontend.patches): affine and photometric alignment against
an analytic texture, verdicts (border, ZNCC, divergence), bookkeeping (append/select/reanchor)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tagvio.errors import ConfigError, GeometryError
from tagvio.frontend import patch_kernel
from tagvio.frontend.patches import STATUS_NAMES, PatchConfig, ReferencePatches, as_float_image

W, H = 320, 240
_RNG = np.random.default_rng(7)
_BLOBS = np.c_[_RNG.uniform(-40, W + 40, (1500, 2)), _RNG.uniform(1.0, 2.5, 1500), _RNG.normal(0, 70, 1500)]


def texture(M: np.ndarray | None = None, gain: float = 1.0, bias: float = 0.0) -> np.ndarray:
    """A sum of Gaussian blobs evaluated exactly at the pixel centres; with ``M`` (2, 3) the image
    of the same scene moved by the affine map x -> M[:, :2] x + M[:, 2] (the blobs' centres move,
    their shapes are warped exactly), times ``gain`` plus ``bias``. uint8."""
    img = np.full((H, W), 120.0)
    A = np.eye(2) if M is None else M[:, :2]
    t = np.zeros(2) if M is None else M[:, 2]
    Ai = np.linalg.inv(A)
    for cx, cy, s, a in _BLOBS:
        c = A @ np.array([cx, cy]) + t
        r = int(np.ceil(6 * s * np.linalg.norm(A, 2)))  # the blob is below 1e-7 of its peak beyond
        u0, u1 = max(int(c[0]) - r, 0), min(int(c[0]) + r + 1, W)
        v0, v1 = max(int(c[1]) - r, 0), min(int(c[1]) + r + 1, H)
        if u0 >= u1 or v0 >= v1:
            continue
        yy, xx = np.mgrid[v0:v1, u0:u1].astype(np.float64)
        dx, dy = xx - c[0], yy - c[1]
        qx = Ai[0, 0] * dx + Ai[0, 1] * dy  # back into the blob's own frame
        qy = Ai[1, 0] * dx + Ai[1, 1] * dy
        img[v0:v1, u0:u1] += a * np.exp(-(qx**2 + qy**2) / (2 * s * s))
    return np.clip(np.rint(gain * img + bias), 0, 255).astype(np.uint8)


def _corners(img: np.ndarray) -> np.ndarray:
    """Shi-Tomasi corners away from the border, refined to sub-pixel, as the frontend's are."""
    c = cv2.goodFeaturesToTrack(img, 60, 0.02, 12, mask=None)[:, 0, :]
    c = c[(c[:, 0] > 70) & (c[:, 0] < W - 80) & (c[:, 1] > 55) & (c[:, 1] < H - 65)]
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    return np.asarray(cv2.cornerSubPix(img, c.reshape(-1, 1, 2).copy(), (5, 5), (-1, -1), crit)[:, 0, :],
                      dtype=np.float64)


@pytest.fixture(scope="module")
def scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    ang = np.deg2rad(6.0)
    A = 1.08 * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]]) @ np.array(
        [[1.0, 0.04], [0.0, 0.97]]
    )
    M = np.c_[A, [-9.3, 4.6]]
    ref = texture()
    return ref, texture(M, gain=1.1, bias=-6.0), M, _corners(ref)


def test_affine_and_photometric_alignment_recovers_the_true_pixels(scene) -> None:  # type: ignore[no-untyped-def]
    ref_img, cur_img, M, uv = scene
    truth = uv @ M[:, :2].T + M[:, 2]
    rp = ReferencePatches()
    rp.append(ref_img, uv)
    start = truth + np.random.default_rng(1).uniform(-0.8, 0.8, truth.shape)  # a KLT-like guess
    res = rp.refine(cur_img, start)
    assert res.ok.all(), res.counts
    err = np.linalg.norm(res.uv - truth, axis=1)
    assert np.max(err) < 0.06, err  # measured max 0.038 px (8-bit images)
    assert np.all(res.zncc > 0.99)
    dA = np.abs(rp._A - M[None, :, :2])  # the deformation, found on 15x15 pixels: a few percent
    assert np.median(dA) < 0.02 and np.max(dA) < 0.1, dA
    assert np.median(np.abs(rp._gb[:, 0] - 1.1)) < 0.02
    # the translation-only start is off by up to 1.1 px; without refinement the error would stay
    assert np.median(np.linalg.norm(start - truth, axis=1)) > 0.4
    assert res.counts["refine_ok"] == uv.shape[0] and res.counts["reanchored"] == 0


def test_the_warp_carries_over_and_large_deformation_reanchors(scene) -> None:  # type: ignore[no-untyped-def]
    ref_img, _, _, uv = scene
    rp = ReferencePatches(PatchConfig(max_scale_change=1.15))
    rp.append(ref_img, uv)
    for s in (1.05, 1.1, 1.2):  # zoom about the image centre, step by step
        M = np.c_[s * np.eye(2), (1 - s) * np.array([W / 2, H / 2])]
        truth = uv @ M[:, :2].T + M[:, 2]
        res = rp.refine(texture(M), truth + 0.3)
        ok = res.ok
        assert ok.sum() >= 0.8 * uv.shape[0], res.counts
        assert np.max(np.linalg.norm(res.uv[ok] - truth[ok], axis=1)) < 0.08  # measured 0.06
        if s < 1.15:
            assert not res.reanchor.any()
    assert res.reanchor[ok].all()  # 1.2 > max_scale_change: new references at the refined pixels
    img = texture(M)
    rp.reanchor(img, res.uv, res.reanchor)
    np.testing.assert_array_equal(rp._A[res.reanchor], np.broadcast_to(np.eye(2), rp._A[res.reanchor].shape))
    res2 = rp.refine(img, res.uv + 0.4)
    again = res.reanchor & res2.ok
    assert again.sum() >= 0.8 * res.reanchor.sum()
    assert np.max(np.linalg.norm(res2.uv[again] - res.uv[again], axis=1)) < 0.02


def test_verdicts_border_wrong_content_and_lost_input(scene) -> None:  # type: ignore[no-untyped-def]
    ref_img, cur_img, M, uv = scene
    truth = uv @ M[:, :2].T + M[:, 2]
    rp = ReferencePatches(PatchConfig(radius_px=7))
    rp.append(ref_img, uv[:4])
    start = truth[:4].copy()
    start[0] = [3.0, 100.0]  # the patch would leave the image
    start[1] = np.nan  # lost by KLT
    other = np.flipud(np.fliplr(cur_img)).copy()  # different content everywhere
    res = rp.refine(cur_img, start)
    names = [STATUS_NAMES[s] for s in res.status]
    assert names[0] == "border" and names[1] == "diverged" and names[2:] == ["ok", "ok"]
    assert np.isnan(res.uv[:2]).all() and res.ok.tolist() == [False, False, True, True]
    bad = rp.refine(other, truth[:4])
    assert not bad.ok.any()  # wrong content: low ZNCC, divergence or a jump beyond max_shift_px
    assert set(bad.status.tolist()) <= {1, 2, 3}


def test_bookkeeping_follows_the_tracks(scene) -> None:  # type: ignore[no-untyped-def]
    ref_img, cur_img, M, uv = scene
    truth = uv @ M[:, :2].T + M[:, 2]
    rp = ReferencePatches()
    rp.append(ref_img, uv[:10])
    rp.append(ref_img, uv[10:])
    assert len(rp) == uv.shape[0]
    keep = np.arange(uv.shape[0]) % 3 != 0
    rp.select(keep)
    assert len(rp) == int(keep.sum())
    res = rp.refine(cur_img, truth[keep] + 0.5)
    fresh = ReferencePatches()
    fresh.append(ref_img, uv[keep])
    np.testing.assert_array_equal(res.uv, fresh.refine(cur_img, truth[keep] + 0.5).uv)  # same references
    assert res.ok.all() and np.max(np.linalg.norm(res.uv - truth[keep], axis=1)) < 0.06
    with pytest.raises(GeometryError, match="references"):
        rp.refine(cur_img, truth)
    empty = ReferencePatches()
    assert empty.refine(cur_img, np.zeros((0, 2))).uv.shape == (0, 2)


def test_float_images_give_the_same_result_as_uint8(scene) -> None:  # type: ignore[no-untyped-def]
    ref_img, cur_img, M, uv = scene
    truth = uv @ M[:, :2].T + M[:, 2]
    a, b = ReferencePatches(), ReferencePatches()
    a.append(ref_img, uv)
    b.append(as_float_image(ref_img), uv)
    ra, rb = a.refine(cur_img, truth + 0.3), b.refine(as_float_image(cur_img), truth + 0.3)
    np.testing.assert_array_equal(ra.uv, rb.uv)
    np.testing.assert_array_equal(ra.zncc, rb.zncc)
    assert ra.ok.all()
    with pytest.raises(GeometryError, match="uint8 or float32, got uint16"):
        a.refine(cur_img.astype(np.uint16), truth)


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="radius_px"):
        PatchConfig(radius_px=1)
    with pytest.raises(ConfigError, match="min_zncc"):
        PatchConfig(min_zncc=0.95, reanchor_zncc=0.9)
    with pytest.raises(ConfigError, match="max_scale_change"):
        PatchConfig(max_scale_change=1.0)


def test_a_track_that_does_not_converge_is_diverged(scene) -> None:  # type: ignore[no-untyped-def]
    """A track whose pixel still moves by more than ``epsilon_px`` in its last iteration has not
    converged: verdict ``diverged`` (not a pixel where the iterations happened to stop). One whose
    pixel settled while the warp's corners still move is ok: its pixel is accurate."""
    ref_img, cur_img, M, uv = scene
    truth = uv @ M[:, :2].T + M[:, 2]
    start = truth + 1.0  # 1.4 px off: the first step moves each track by about that much
    one = ReferencePatches(PatchConfig(max_iterations=1))
    one.append(ref_img, uv)
    res = one.refine(cur_img, start)
    assert [STATUS_NAMES[s] for s in res.status] == ["diverged"] * uv.shape[0], res.counts
    assert np.isnan(res.uv).all() and res.counts["refine_diverged"] == uv.shape[0]
    rp = ReferencePatches()  # 4 iterations: most warps still move, nearly every pixel settled
    rp.append(ref_img, uv)
    res = rp.refine(cur_img, start)
    assert res.ok.sum() >= uv.shape[0] - 2, res.counts  # measured 15 of 17
    assert np.max(np.linalg.norm(res.uv[res.ok] - truth[res.ok], axis=1)) < 0.06


@pytest.mark.skipif(patch_kernel.kernel() is None, reason="numba is not installed: only the numpy path")
def test_the_compiled_loop_gives_the_numpy_paths_verdicts_and_pixels(scene) -> None:  # type: ignore[no-untyped-def]
    """``PatchConfig(compiled=True)`` (numba, exact bilinear samples) against the numpy path
    (``cv2.remap``, samples at 1/32 px): the same verdicts, pixels within 0.01 px, both accurate."""
    ref_img, cur_img, M, uv = scene
    truth = uv @ M[:, :2].T + M[:, 2]
    rng = np.random.default_rng(3)
    starts = [truth + rng.uniform(-0.8, 0.8, truth.shape), truth + 1.0]
    edge = truth.copy()
    edge[0] = [3.0, 200.0]  # the patch leaves the image: border
    edge[1] = np.nan  # not refined
    starts.append(edge)
    other = texture(np.c_[np.eye(2), [40.0, -25.0]])  # wrong content: zncc
    for cfg_kw, img, start in [({}, cur_img, starts[0]), ({"max_iterations": 1}, cur_img, starts[1]),
                               ({}, cur_img, starts[1]), ({}, cur_img, starts[2]), ({}, other, starts[0])]:
        out = []
        for compiled in (True, False):
            rp = ReferencePatches(PatchConfig(compiled=compiled, **cfg_kw))
            rp.append(ref_img, uv)
            out.append((rp.refine(img, start), rp._A.copy(), rp._gb.copy()))
        (c, cA, cgb), (n, nA, ngb) = out
        assert [STATUS_NAMES[s] for s in c.status] == [STATUS_NAMES[s] for s in n.status], cfg_kw
        assert dict(c.counts) == dict(n.counts)
        np.testing.assert_allclose(c.uv[c.ok], n.uv[n.ok], atol=0.01)
        np.testing.assert_allclose(c.zncc[c.ok], n.zncc[n.ok], atol=1e-3)
        np.testing.assert_allclose(cA, nA, atol=0.01)
        np.testing.assert_allclose(cgb, ngb, atol=0.01, rtol=0.01)
        if img is cur_img and c.ok.any():
            assert np.max(np.linalg.norm(c.uv[c.ok] - truth[c.ok], axis=1)) < 0.06
    assert (~c.ok).sum() > 0.8 * uv.shape[0]  # the wrong content: lost (diverged, zncc) in both
