"""Tests of lbds.tools.restoration.

Restoration quality is measured as PSNR (dB, [0, 1] scale, result clipped to [0, 1]) against
the sharp image over the whole frame, on skimage's camera image at 256x256.
"""

from __future__ import annotations

import math
from typing import Any, Literal, cast

import cv2
import numpy as np
import pytest
from skimage import data

from lbds.dataset.psf import linear_psf
from lbds.tools import restoration as d
from lbds.tools.benchmark.methods import DEFAULT_PARAMS, SINGLE_FRAME
from lbds.tools.metrics import psnr
from lbds.tools.restoration import boundary
from lbds.tools.restoration import fft as restoration_fft
from lbds.tools.restoration.krishnan_fergus import hyper_laplacian_shrinkage


@pytest.fixture(scope="module")
def sharp() -> np.ndarray:
    img = cv2.resize(data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    return (img.astype(np.float32) / 255.0).astype(np.float32)


@pytest.fixture(scope="module")
def psf() -> np.ndarray:
    return linear_psf(15.0, 0.3)


@pytest.fixture(scope="module")
def blurred(sharp: np.ndarray, psf: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(1)
    b = d.blur(sharp, psf) + rng.normal(0.0, 0.005, sharp.shape)
    return b.astype(np.float32)


def _score(sharp: np.ndarray, image: np.ndarray) -> float:
    return psnr(sharp, np.clip(image, 0.0, 1.0))


# ------------------------------------------------------------------------------------------
# PSF helper and forward model
# ------------------------------------------------------------------------------------------


def test_linear_psf_is_a_normalised_centred_line() -> None:
    k = linear_psf(20.0, 0.0)
    assert k.shape[0] == k.shape[1] and k.shape[0] % 2 == 1
    assert k.min() >= 0 and k.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(k, k[::-1, ::-1], atol=1e-12)  # centred
    profile = k.sum(axis=0)
    x = np.arange(len(profile)) - len(profile) // 2
    # box of width 20 convolved with a 1-px triangle: variance 20^2 / 12 + 1 / 6
    assert np.sum(profile * x**2) == pytest.approx(400 / 12 + 1 / 6, rel=1e-3)
    assert np.allclose(k.sum(axis=1)[: k.shape[0] // 2], 0)  # a horizontal line


def test_linear_psf_angle_and_degenerate_cases() -> None:
    horizontal = linear_psf(9.0, 0.0)
    vertical = linear_psf(9.0, math.pi / 2)
    np.testing.assert_allclose(vertical, horizontal.T, atol=1e-12)
    diag = linear_psf(10.0, math.pi / 4)  # towards +y (rows down): down and to the right
    c = diag.shape[0] // 2
    assert diag[c + 2, c + 2] > 0 and diag[c - 2, c + 2] == 0
    delta = linear_psf(0.0, 1.0)
    assert delta.shape == (1, 1) and delta[0, 0] == 1.0
    assert linear_psf(5.0, 0.0, size=11).shape == (11, 11)
    with pytest.raises(ValueError, match="size"):
        linear_psf(20.0, 0.0, size=5)
    with pytest.raises(ValueError, match="length_px"):
        linear_psf(-1.0, 0.0)


def test_linear_psf_keeps_the_box_zeros() -> None:
    k = linear_psf(20.0, 0.0).sum(axis=0)
    n = 200
    spectrum = np.abs(np.fft.rfft(k, n))
    assert spectrum[n // 20] < 1e-3  # f = 1 / 20 cycles per pixel
    assert spectrum[n // 40] > 0.5  # but not half-way


@pytest.mark.parametrize("method", ["wiener", "rl", "krishnan", "mid"])
def test_oblique_linear_psf_blurs_and_deblurs_consistently(sharp: np.ndarray, method: str) -> None:
    """One kernel convention: a 30° blur made with linear_psf is undone by the bench's methods
    (their default parameters) given the same kernel, and not by its mirror image (the second
    convention lbds once had: Krishnan-Fergus fell from 24.9 to 12.7 dB with the two mixed)."""
    kernel = linear_psf(30.0, math.radians(30.0))
    mirror = linear_psf(30.0, math.radians(-30.0))
    assert kernel.shape == (27, 27)  # the smallest odd size that holds the segment
    c = kernel.shape[0] // 2
    assert kernel[c + 7, c + 12] > 0 and kernel[c - 7, c + 12] == 0  # towards +y: rows down
    rng = np.random.default_rng(3)
    blurred = (d.blur(sharp, kernel) + rng.normal(0.0, 0.005, sharp.shape)).astype(np.float32)
    params = DEFAULT_PARAMS[method]
    if method == "mid":  # with a horizontal partner, as the rail pairs frames

        def restore(k: np.ndarray) -> np.ndarray:
            partner_kernel = linear_psf(20.0, 0.0)
            partner = d.blur(sharp, partner_kernel).astype(np.float32)
            return d.multi_image([blurred, partner], [k, partner_kernel], **params)

    else:

        def restore(k: np.ndarray) -> np.ndarray:
            return getattr(d, SINGLE_FRAME[method])(blurred, k, **params)

    consistent, mixed = _score(sharp, restore(kernel)), _score(sharp, restore(mirror))
    assert consistent > _score(sharp, blurred) + 2.5
    # mid: the partner's frequencies make up for part of the wrong kernel
    assert consistent > mixed + (2.0 if method == "mid" else 4.0)


def test_blur_periodic_matches_circular_convolution() -> None:
    rng = np.random.default_rng(0)
    img = rng.random((32, 40))
    k = rng.random((3, 5))
    out = d.blur(img, k, boundary="periodic")
    k = k / k.sum()
    ref = np.zeros_like(img)
    for i in range(3):
        for j in range(5):
            ref += k[i, j] * np.roll(img, (i - 1, j - 2), axis=(0, 1))
    np.testing.assert_allclose(out, ref, atol=1e-12)


# ------------------------------------------------------------------------------------------
# single-image methods
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "params", "gain_db"),
    [
        (d.wiener, {"nsr": 1e-2}, 1.5),
        (d.richardson_lucy, {"iterations": 30}, 2.0),
        (d.krishnan_fergus, {}, 3.0),
        (d.krishnan_fergus, {"alpha": 0.5}, 3.0),
        (d.krishnan_fergus, {"alpha": 1.0}, 2.0),
    ],
)
def test_methods_restore_better_than_the_blurred_input(
    sharp: np.ndarray,
    psf: np.ndarray,
    blurred: np.ndarray,
    method: d.DeblurFn,
    params: dict[str, float],
    gain_db: float,
) -> None:
    restored = method(blurred, psf, **params)
    assert restored.shape == sharp.shape and restored.dtype == np.float32
    assert _score(sharp, restored) > _score(sharp, blurred) + gain_db


def test_pad_boundary_beats_periodic_on_a_non_periodic_frame(
    sharp: np.ndarray, psf: np.ndarray, blurred: np.ndarray
) -> None:
    padded = d.wiener(blurred, psf, nsr=1e-3)
    periodic = d.wiener(blurred, psf, nsr=1e-3, boundary="periodic")
    assert _score(sharp, padded) > _score(sharp, periodic) + 1.0


@pytest.mark.parametrize(
    ("method", "params", "worst_db"),
    [(d.wiener, {"nsr": 1e-2}, -2.5), (d.richardson_lucy, {}, -2.0), (d.krishnan_fergus, {}, -5.0)],
)
def test_pad_boundary_restores_every_border_near_what_the_surroundings_allow(
    method: d.DeblurFn, params: dict[str, float], worst_db: float
) -> None:
    # a frame cut from a blurred scene: its borders' blur holds scene the frame does not
    scene = cv2.resize(data.camera(), (320, 320), interpolation=cv2.INTER_AREA) / 255.0
    psf = linear_psf(20.0, math.radians(30.0))
    rng = np.random.default_rng(5)
    whole = np.clip(d.blur(scene, psf) + rng.normal(0, 0.005, scene.shape), 0, 1)
    whole = whole.astype(np.float32)
    inside = (slice(32, -32), slice(32, -32))
    frame, sharp = np.ascontiguousarray(whole[inside]), scene[inside]
    with_surroundings = method(whole, psf, **params)[inside]
    band = 12
    edges = {
        "top": (slice(0, band), slice(band, -band)),
        "bottom": (slice(-band, None), slice(band, -band)),
        "left": (slice(band, -band), slice(0, band)),
        "right": (slice(band, -band), slice(-band, None)),
    }

    def loss(restored: np.ndarray) -> dict[str, float]:
        return {
            name: psnr(sharp[part], restored[part]) - psnr(sharp[part], with_surroundings[part])
            for name, part in edges.items()
        }

    padded = loss(method(frame, psf, **params))
    reflected = loss(method(frame, psf, boundary="reflect", **params))
    # measured: Wiener -1.8, R-L -1.1, Krishnan-Fergus -4.4 dB; with reflection -7.4, -8.2, -14.6
    assert min(padded.values()) > worst_db, padded
    assert min(padded.values()) > min(reflected.values()) + 2.0, (padded, reflected)


def test_methods_restoring_one_frame_estimate_its_padding_once(
    monkeypatch: pytest.MonkeyPatch, blurred: np.ndarray, psf: np.ndarray
) -> None:
    estimates: list[int] = []
    estimate = boundary.unseen_padding

    def counted(*args: Any, **kwargs: Any) -> np.ndarray:
        estimates.append(1)
        return estimate(*args, **kwargs)

    monkeypatch.setattr(boundary, "unseen_padding", counted)
    monkeypatch.setattr(boundary, "PADDINGS", boundary.RecentPaddings(size=8))
    frame = blurred.astype(np.float32)
    first = d.wiener(frame, psf, nsr=0.01)
    assert len(estimates) == 2  # right and bottom
    # the same grid width, but at least 16 rows of padding where Wiener has 2 PSF heights (14)
    krishnan = d.krishnan_fergus(frame, psf)
    assert len(estimates) == 3
    again = d.wiener(frame, psf, nsr=0.01)
    assert len(estimates) == 3
    np.testing.assert_array_equal(again, first)
    d.wiener(np.ascontiguousarray(frame[::-1]), psf, nsr=0.01)  # another frame
    assert len(estimates) == 5
    # what was kept is what a fresh estimate gives
    monkeypatch.setattr(boundary, "PADDINGS", boundary.RecentPaddings(size=8))
    np.testing.assert_array_equal(d.krishnan_fergus(frame, psf), krishnan)
    assert len(estimates) == 7


def test_wiener_inverts_a_circular_blur_exactly_without_shift() -> None:
    rng = np.random.default_rng(2)
    img = rng.random((48, 64))
    # centre 0.6 > 0.4 = sum of the rest: |H| >= 0.2 everywhere, and asymmetric (tests the centring)
    k = np.array([[0.0, 0.1, 0.0], [0.05, 0.6, 0.15], [0.0, 0.1, 0.0]])
    g = d.blur(img, k, boundary="periodic")
    out = d.wiener(g, k, nsr=0.0, boundary="periodic")
    np.testing.assert_allclose(out, img, atol=1e-9)


def test_richardson_lucy_identity_psf_and_transposed_path(sharp: np.ndarray) -> None:
    delta = np.zeros((5, 5))
    delta[2, 2] = 1
    out = d.richardson_lucy(sharp, delta, iterations=5)
    np.testing.assert_allclose(out, sharp, atol=1e-5)
    k = np.zeros((9, 9))
    k[4, 1:8] = 1.0  # horizontal: the row-wise path
    blurred = d.blur(sharp, k)
    rows = d.richardson_lucy(blurred, k, iterations=10)
    cols = d.richardson_lucy(np.ascontiguousarray(blurred.T), k.T, iterations=10)
    np.testing.assert_allclose(cols.T, rows, atol=1e-5)
    general = d.richardson_lucy(blurred, k + 1e-12, iterations=10, boundary="pad")
    # the 2-D path (PSF support not one row) gives the same restoration in the interior
    np.testing.assert_allclose(general[20:-20, 20:-20], rows[20:-20, 20:-20], atol=2e-3)


def test_scipy_fft_fallback_gives_the_same_results(
    monkeypatch: pytest.MonkeyPatch, sharp: np.ndarray, blurred: np.ndarray, psf: np.ndarray
) -> None:
    horizontal = linear_psf(9, 0.0)
    fast = [
        d.richardson_lucy(blurred, psf, iterations=5),
        d.richardson_lucy(blurred, horizontal, iterations=5),
        d.krishnan_fergus(blurred, psf),
    ]
    monkeypatch.setattr(restoration_fft, "POCKETFFT", None)
    slow = [
        d.richardson_lucy(blurred, psf, iterations=5),
        d.richardson_lucy(blurred, horizontal, iterations=5),
        d.krishnan_fergus(blurred, psf),
    ]
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_dtypes_and_channels(sharp: np.ndarray, psf: np.ndarray, blurred: np.ndarray) -> None:
    as64 = d.wiener(blurred.astype(np.float64), psf, nsr=1e-2)
    assert as64.dtype == np.float64
    as8 = np.rint(np.clip(blurred, 0, 1) * 255).astype(np.uint8)
    out8 = d.wiener(as8, psf, nsr=1e-2)
    assert out8.dtype == np.float32
    assert 0.4 < float(out8.mean()) < 0.6  # [0, 1] scale
    rgb = np.stack([blurred, blurred * 0.5, blurred * 0.25], axis=-1)
    out = d.krishnan_fergus(rgb, psf)
    grey = d.krishnan_fergus(blurred, psf)
    assert out.shape == rgb.shape
    np.testing.assert_allclose(out[..., 0], grey, atol=1e-6)


def test_invalid_arguments(blurred: np.ndarray, psf: np.ndarray) -> None:
    with pytest.raises(ValueError, match="nsr"):
        d.wiener(blurred, psf, nsr=-1.0)
    with pytest.raises(ValueError, match="psf"):
        d.wiener(blurred, -psf, nsr=1e-2)
    with pytest.raises(ValueError, match="psf"):
        d.richardson_lucy(blurred, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="blurred"):
        d.richardson_lucy(blurred[0], psf)
    with pytest.raises(ValueError, match="alpha"):
        d.krishnan_fergus(blurred, psf, alpha=1.5)
    with pytest.raises(ValueError, match="boundary"):
        d.wiener(blurred, psf, nsr=1e-2, boundary=cast(Any, "zero"))


@pytest.mark.parametrize("alpha", [0.5, 2.0 / 3.0])
def test_hyper_laplacian_shrinkage_is_the_exact_minimiser(alpha: float) -> None:
    v = np.linspace(0.0, 1.0, 41)
    for beta in (1.0, 8.0, 64.0, 181.0):
        w = hyper_laplacian_shrinkage(v, alpha, beta)
        grid = np.linspace(0.0, 1.0, 200001)
        cost = grid[None, :] ** alpha + 0.5 * beta * (grid[None, :] - v[:, None]) ** 2
        brute = grid[np.argmin(cost, axis=1)]
        np.testing.assert_allclose(w, brute, atol=2e-5)
        nonzero = w > 0
        if alpha == 0.5 and np.any(nonzero):  # the cubic of Krishnan & Fergus
            ww, vv = w[nonzero], v[nonzero]
            residual = ww**3 - 2 * vv * ww**2 + vv**2 * ww - 1 / (4 * beta**2)
            np.testing.assert_allclose(residual, 0, atol=1e-9)
        if alpha == 2.0 / 3.0 and np.any(nonzero):  # the quartic
            ww, vv = w[nonzero], v[nonzero]
            residual = ww**4 - 3 * vv * ww**3 + 3 * vv**2 * ww**2 - vv**3 * ww + 8 / (27 * beta**3)
            np.testing.assert_allclose(residual, 0, atol=1e-9)


# ------------------------------------------------------------------------------------------
# multi-image
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def box_pair(sharp: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """A 256x240 frame blurred (circularly) by horizontal boxes of 20 and 30 px."""
    img = sharp[:, :240].astype(np.float64)
    psfs = [np.ones((1, 20)) / 20, np.ones((1, 30)) / 30]
    rng = np.random.default_rng(3)
    frames = [d.blur(img, k, boundary="periodic") + rng.normal(0, 1e-4, img.shape) for k in psfs]
    return img, frames, psfs


@pytest.mark.parametrize("mode", ["select", "regularised"])
def test_multi_image_recovers_a_zero_of_one_psf(
    box_pair: tuple[np.ndarray, list[np.ndarray], list[np.ndarray]], mode: str
) -> None:
    img, frames, psfs = box_pair
    u = 240 // 20  # 12 cycles per frame width: a zero of the 20 px box, not of the 30 px box
    h20 = np.abs(np.fft.rfft(np.ones(20) / 20, 240))
    h30 = np.abs(np.fft.rfft(np.ones(30) / 30, 240))
    assert h20[u] < 1e-12 and h30[u] > 0.1
    truth = np.fft.rfft2(img)[:, u]

    def rel_error(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.fft.rfft2(x)[:, u] - truth) / np.linalg.norm(truth))

    out = d.multi_image(frames, psfs, nsr=1e-6, mode=cast(Any, mode), boundary="periodic")
    single = d.wiener(frames[0], psfs[0], nsr=1e-6, boundary="periodic")
    assert rel_error(out) < 0.05
    assert rel_error(single) > 0.95
    assert psnr(img, np.clip(out, 0, 1)) > psnr(img, np.clip(single, 0, 1)) + 3.0


def test_multi_image_rl_recovers_a_zero_of_one_psf(
    box_pair: tuple[np.ndarray, list[np.ndarray], list[np.ndarray]],
) -> None:
    img, frames, psfs = box_pair
    u = 240 // 20  # a zero of the 20 px box, not of the 30 px box
    truth = np.fft.rfft2(img)[:, u]

    def rel_error(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.fft.rfft2(x)[:, u] - truth) / np.linalg.norm(truth))

    out = d.multi_image(frames, psfs, mode="rl", iterations=300, boundary="periodic")
    singles = [
        d.richardson_lucy(f, k, iterations=300, boundary="periodic")
        for f, k in zip(frames, psfs, strict=True)
    ]
    assert rel_error(out) < 0.05
    assert rel_error(singles[0]) > 0.8
    assert psnr(img, np.clip(out, 0, 1)) > max(psnr(img, np.clip(s, 0, 1)) for s in singles) + 1.0


def test_multi_image_rl_of_one_scene_twice_is_richardson_lucy(
    blurred: np.ndarray, psf: np.ndarray
) -> None:
    out = d.multi_image([blurred, blurred], [psf, psf], mode="rl", iterations=12)
    np.testing.assert_allclose(out, d.richardson_lucy(blurred, psf, iterations=12), atol=2e-6)
    assert out.dtype == np.float32 and np.all(out >= 0)


def test_multi_image_shared_zero_is_not_blown_up(
    box_pair: tuple[np.ndarray, list[np.ndarray], list[np.ndarray]],
) -> None:
    img, _, _ = box_pair
    psfs = [np.ones((1, 20)) / 20, np.ones((1, 40)) / 40]  # both vanish at 12 cycles
    rng = np.random.default_rng(4)
    frames = [d.blur(img, k, boundary="periodic") + rng.normal(0, 1e-3, img.shape) for k in psfs]
    modes: tuple[Literal["select", "regularised"], ...] = ("select", "regularised")
    for mode in modes:
        out = d.multi_image(frames, psfs, nsr=1e-3, mode=mode, boundary="periodic")
        assert np.all(np.isfinite(out)) and np.abs(out).max() < 2.0
        assert psnr(img, np.clip(out, 0, 1)) > psnr(img, np.clip(frames[0], 0, 1))


def test_multi_image_pad_boundary_and_three_frames(
    sharp: np.ndarray,
) -> None:
    psfs = [linear_psf(20, 0.0), linear_psf(30, 0.0), linear_psf(15, 1.2)]
    rng = np.random.default_rng(5)
    frames = [
        (d.blur(sharp, k) + rng.normal(0, 0.003, sharp.shape)).astype(np.float32) for k in psfs
    ]
    out = d.multi_image(frames, psfs)
    assert out.dtype == np.float32 and out.shape == sharp.shape
    best_single = max(
        _score(sharp, d.wiener(f, k, nsr=1e-3)) for f, k in zip(frames, psfs, strict=True)
    )
    assert _score(sharp, out) > best_single
    assert _score(sharp, d.multi_image(frames, psfs, mode="regularised")) > best_single


def test_multi_image_invalid_arguments(sharp: np.ndarray) -> None:
    k = linear_psf(5, 0)
    with pytest.raises(ValueError, match="psfs"):
        d.multi_image([sharp, sharp], [k])
    with pytest.raises(ValueError, match="shape"):
        d.multi_image([sharp, sharp[:-1]], [k, k])
    with pytest.raises(ValueError, match="mode"):
        d.multi_image([sharp, sharp], [k, k], mode=cast(Any, "max"))
    with pytest.raises(ValueError, match="empty"):
        d.multi_image([], [])


# ------------------------------------------------------------------------------------------
# spatially varying
# ------------------------------------------------------------------------------------------


def _grid_centers(shape: tuple[int, ...], gy: int, gx: int) -> np.ndarray:
    h, w = shape[:2]
    ys = (np.arange(gy) + 0.5) * h / gy
    xs = (np.arange(gx) + 0.5) * w / gx
    return np.stack(np.meshgrid(xs, ys), axis=-1)  # (gy, gx, 2) as (x, y)


def test_spatially_varying_blend_is_a_partition_of_unity(sharp: np.ndarray) -> None:
    k = linear_psf(7, 0.0)
    grid = np.broadcast_to(k, (3, 4, *k.shape))
    centers = _grid_centers(sharp.shape, 3, 4)
    out = d.spatially_varying(lambda b, p: b, sharp, grid, centers)
    np.testing.assert_allclose(out, sharp, atol=1e-6)


def test_spatially_varying_with_one_kernel_matches_the_global_method(
    sharp: np.ndarray, psf: np.ndarray, blurred: np.ndarray
) -> None:
    grid = np.broadcast_to(psf, (2, 2, *psf.shape))
    centers = _grid_centers(sharp.shape, 2, 2)
    tiled = d.spatially_varying("wiener", blurred, grid, centers, nsr=1e-2)
    whole = d.wiener(blurred, psf, nsr=1e-2)
    assert abs(_score(sharp, tiled) - _score(sharp, whole)) < 0.5
    assert float(np.mean(np.abs(tiled - whole))) < 0.01


def test_spatially_varying_beats_a_single_kernel(sharp: np.ndarray) -> None:
    left, right = linear_psf(15, 0.0), linear_psf(15, math.pi / 2)
    bl, br = d.blur(sharp, left), d.blur(sharp, right)
    x = np.arange(sharp.shape[1])
    blend = np.clip((x - 96) / 64, 0, 1)[None, :]  # left kernel up to x=96, right from x=160
    blurred = ((1 - blend) * bl + blend * br).astype(np.float32)
    grid = np.stack([left, right])[None]  # (1, 2, k, k)
    centers = np.array([[[64.0, 128.0], [192.0, 128.0]]])
    tiled = d.spatially_varying("krishnan_fergus", blurred, grid, centers)
    single = d.krishnan_fergus(blurred, left)
    # scored where one kernel holds (the transition zone is no convolution at all)
    for cols in (slice(0, 96), slice(160, 256)):
        assert (
            _score(sharp[:, cols], tiled[:, cols]) > _score(sharp[:, cols], blurred[:, cols]) + 1.5
        )
    right_cols = slice(160, 256)
    assert _score(sharp[:, right_cols], tiled[:, right_cols]) > (
        _score(sharp[:, right_cols], single[:, right_cols]) + 5.0
    )


def test_filter_flow_with_one_kernel_is_the_uniform_method(
    sharp: np.ndarray, psf: np.ndarray, blurred: np.ndarray
) -> None:
    grid = np.broadcast_to(psf, (3, 4, *psf.shape))
    for blend in (1.0, 0.25):
        out = d.richardson_lucy_varying(
            blurred, grid, _grid_centers(sharp.shape, 3, 4), iterations=20, blend=blend
        )
        np.testing.assert_allclose(out, d.richardson_lucy(blurred, psf, iterations=20), atol=2e-5)


def test_filter_flow_restores_two_kernels_better_than_either(sharp: np.ndarray) -> None:
    left, right = linear_psf(15, 0.0), linear_psf(15, math.pi / 2)
    bl, br = d.blur(sharp, left), d.blur(sharp, right)
    x = np.arange(sharp.shape[1])
    blend = np.clip((x - 96) / 64, 0, 1)[None, :]
    blurred = ((1 - blend) * bl + blend * br).astype(np.float32)
    grid = np.stack([left, right])[None]
    centers = np.array([[[64.0, 128.0], [192.0, 128.0]]])
    out = d.richardson_lucy_varying(blurred, grid, centers, blend=1.0)
    for cols, wrong in ((slice(0, 96), right), (slice(160, 256), left)):
        single = d.richardson_lucy(blurred, wrong)
        assert _score(sharp[:, cols], out[:, cols]) > _score(sharp[:, cols], single[:, cols]) + 3
        assert _score(sharp[:, cols], out[:, cols]) > _score(sharp[:, cols], blurred[:, cols]) + 2
    with pytest.raises(ValueError, match="blend must be in"):
        d.richardson_lucy_varying(blurred, grid, centers, blend=1.5)


def test_spatially_varying_multi(sharp: np.ndarray) -> None:
    k1, k2 = linear_psf(20, 0.0), linear_psf(30, 0.0)
    frames = [d.blur(sharp, k1), d.blur(sharp, k2)]
    grids = [np.broadcast_to(k1, (2, 1, *k1.shape)), np.broadcast_to(k2, (2, 1, *k2.shape))]
    centers = _grid_centers(sharp.shape, 2, 1)
    out = d.spatially_varying_multi(frames, grids, centers, nsr=1e-3)
    assert _score(sharp, out) > _score(sharp, frames[0]) + 3.0


def test_spatially_varying_invalid_arguments(sharp: np.ndarray) -> None:
    k = linear_psf(5, 0.0)
    grid = np.broadcast_to(k, (2, 2, *k.shape))
    bad = _grid_centers(sharp.shape, 2, 2)
    bad[0, 1, 1] += 5.0  # not rectilinear
    with pytest.raises(ValueError, match="rectilinear"):
        d.spatially_varying("wiener", sharp, grid, bad, nsr=1e-2)
    with pytest.raises(ValueError, match="centers"):
        d.spatially_varying("wiener", sharp, grid, np.zeros((2, 3, 2)), nsr=1e-2)
    with pytest.raises(ValueError, match="method"):
        d.spatially_varying("lucy", sharp, grid, _grid_centers(sharp.shape, 2, 2))


def test_fft_threads_from_lbds_threads_and_the_same_result(monkeypatch: pytest.MonkeyPatch) -> None:
    from lbds.schemas.errors import ConfigError
    from lbds.tools.restoration import fft

    rng = np.random.default_rng(5)
    image = rng.random((64, 80)).astype(np.float32)
    kernel = linear_psf(9.0, 0.3)
    try:
        monkeypatch.setenv("LBDS_THREADS", "2")
        d.set_fft_threads(None)
        assert fft.threads() == 2
        two = d.richardson_lucy(image, kernel, iterations=5)
        d.set_fft_threads(1)
        assert fft.threads() == 1
        np.testing.assert_allclose(d.richardson_lucy(image, kernel, iterations=5), two, atol=1e-6)
        for bad in ("0", "two", "-3"):
            monkeypatch.setenv("LBDS_THREADS", bad)
            with pytest.raises(ConfigError, match=r"LBDS_THREADS=.*whole number of threads"):
                d.set_fft_threads(None)
    finally:
        monkeypatch.delenv("LBDS_THREADS", raising=False)
        d.set_fft_threads(None)
