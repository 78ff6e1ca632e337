"""The scene beyond the frame: how the FFT methods pad a frame (``boundary="pad"``).

An FFT method sees the frame as periodic, so whatever fills the padding between the bottom/right
edge and the wrapped-around top/left edge is, to the method, part of the blurred image. The
blur near a border mixes in scene the frame never saw; a padding that is not the blur of *some*
scene (a reflection, a cross-fade) then rings from every border inwards, by 7-14 dB in the outer
16 px of a 15-30 px blur (``bench/deblur_borders.py``). :func:`extend_frame` fills the padding
with the blur of an estimate of that unseen scene: a few iterations of Richardson-Lucy with the
unknown boundary (:func:`~lbds.tools.restoration.rl_update.richardson_lucy_grid`, Bertero &
Boccacci 2005) estimate it, its blur replaces the padding, and the observed pixels stay as they
were, so all four borders are treated alike. Every method takes this frame. (Richardson-Lucy
could run the unknown-boundary update on the whole deconvolution instead; on the rail's 90-130
px blur that put spikes of up to 3x white into the outermost columns.)

The estimate needs only the frame's pixels near its borders, so it runs on two narrow strips,
not the whole grid: for the right-hand padding, the frame's last and first ``context`` columns
on either side of the padding (as the periodic grid joins them), with an unobserved gap after
them that breaks the strip's own wrap-around; then the same for the bottom padding, on rows of
the frame already extended to the right (so the corner comes with them). On a 1280 × 960 frame
with a 30 px blur the two strips hold about a third of the grid's pixels, with a horizontal
(one-row) PSF a tenth. The last few paddings are kept, so that the methods restoring one frame on
one grid estimate its padding once.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict

import numpy as np
import scipy.fft as sfft

from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.fft import irfft2, pad_image, rfft2, transfer_function
from lbds.tools.restoration.inputs import Boundary, Psf
from lbds.tools.restoration.rl_update import richardson_lucy_grid

__all__ = ["EXTENSION_ITERATIONS", "Band", "extend_frame", "extend_frame_bands"]

#: Rows (or columns) ``start, stop`` of a frame's border and the PSF that blurred it there.
Band = tuple[int, int, Psf]

#: Richardson-Lucy iterations of the unseen scene's estimate: 10 cut the median border loss of
#: Wiener, R-L and Krishnan-Fergus from 7, 7.5 and 14 dB to 2.4, 3.2 and 5 dB
#: (``bench/deblur_borders.py``); 40 gained a further 0.3-1.5 dB at four times the cost.
#: ``CONTEXT`` kernel supports of the frame on either side of the padding go into a strip
#: (1 lost 0.3-1.4 dB more, 4 gained nothing).
EXTENSION_ITERATIONS = 10
CONTEXT = 2


def extend_frame(
    frame: AnyFloatArray,
    psf: Psf,
    shape: tuple[int, int],
    boundary: Boundary,
    *,
    iterations: int = EXTENSION_ITERATIONS,
) -> AnyFloatArray:
    """``frame`` ``(H, W)`` on the FFT grid ``shape`` (``>= (H, W)``), at its top-left corner.

    Args:
        frame: one channel, float.
        psf: the PSF that blurred it.
        shape: the FFT grid.
        boundary: ``"pad"``: the padding is the blur of the unseen scene's estimate (module
            docstring); ``"reflect"``: a symmetric reflection cross-faded from the bottom/right
            edge into the top/left one (:func:`~lbds.tools.restoration.fft.pad_image`), also
            where the PSF does not reach (a padded axis it does not blur along);
            ``"periodic"``: the frame as it is (``shape`` must be its own).

    Returns:
        ``(shape)`` array in the frame's dtype.
    """
    out = pad_image(frame, shape)
    if boundary != "pad":
        return out
    height, width = frame.shape
    if shape[1] > width and psf.shape[1] > 1:  # the right-hand padding depends on its width
        key = _padding_key(frame, psf, f"right {shape[1]} {iterations}")
        right = PADDINGS.get(key)
        if right is None:
            right = PADDINGS.put(key, unseen_padding(out[:height], width, psf, iterations))
        out[:height, width:] = right
    if shape[0] > height and psf.shape[0] > 1:  # the bottom one on the whole grid
        key = _padding_key(frame, psf, f"bottom {shape} {iterations}")
        bottom = PADDINGS.get(key)
        if bottom is None:
            turned = Psf(np.ascontiguousarray(psf.values.T), (psf.center[1], psf.center[0]))
            strip = unseen_padding(np.ascontiguousarray(out.T), height, turned, iterations)
            bottom = PADDINGS.put(key, strip.T)
        out[height:] = bottom
    return out


def extend_frame_bands(
    frame: AnyFloatArray,
    rows: list[Band],
    columns: list[Band],
    shape: tuple[int, int],
    boundary: Boundary,
    *,
    iterations: int = EXTENSION_ITERATIONS,
) -> AnyFloatArray:
    """:func:`extend_frame` where the blur changes along the borders (a PSF grid).

    The right-hand padding is estimated band by band of ``rows``, each with its PSF and one
    support of rows on either side; then the bottom padding band by band of ``columns`` of the
    frame extended to the right (the last band should reach across the right-hand padding,
    ``shape[1]``). Bands of one PSF are estimated as one.

    Args:
        frame: one channel ``(H, W)``, float.
        rows: bands tiling ``0 .. H``, with the PSF of the left and right borders there.
        columns: bands tiling ``0 .. shape[1]``, with the PSF of the top and bottom borders.
        shape, boundary, iterations: as :func:`extend_frame`.
    """
    out = pad_image(frame, shape)
    if boundary != "pad":
        return out
    rows, columns = _merged(rows), _merged(columns)
    height, width = frame.shape
    digest = _padding_key(frame, Psf(np.ones((1, 1), frame.dtype), (0, 0)), "bands")
    if shape[1] > width:
        for r0, r1, k in rows:
            if k.shape[1] == 1:  # no blur across this band's borders: the first guess stays
                continue
            a, b = max(0, r0 - k.shape[0]), min(height, r1 + k.shape[0])
            key = _band_key(digest, k, f"right {shape[1]} {iterations} {a} {b}")
            right = PADDINGS.get(key)
            if right is None:
                right = PADDINGS.put(key, unseen_padding(out[a:b], width, k, iterations))
            out[r0:r1, width:] = right[r0 - a : r1 - a]
    if shape[0] > height:
        for c0, c1, k in columns:
            if k.shape[0] == 1:
                continue
            a, b = max(0, c0 - k.shape[1]), min(shape[1], c1 + k.shape[1])
            key = _band_key(digest, k, f"bottom {shape} {iterations} {a} {b}")
            bottom = PADDINGS.get(key)
            if bottom is None:
                turned = Psf(np.ascontiguousarray(k.values.T), (k.center[1], k.center[0]))
                strip = unseen_padding(np.ascontiguousarray(out[:, a:b].T), height, turned,
                                       iterations)  # fmt: skip
                bottom = PADDINGS.put(key, strip.T)
            out[height:, c0:c1] = bottom[:, c0 - a : c1 - a]
    return out


def _merged(bands: list[Band]) -> list[Band]:
    """Neighbouring bands of one PSF as one (one PSF everywhere: :func:`extend_frame`'s)."""
    out: list[Band] = []
    for band in bands:
        if out and _same(out[-1][2], band[2]):
            out[-1] = (out[-1][0], band[1], band[2])
        else:
            out.append(band)
    return out


def _same(a: Psf, b: Psf) -> bool:
    return a.center == b.center and np.array_equal(a.values, b.values)


def _band_key(digest: bytes, psf: Psf, which: str) -> bytes:
    """:func:`_padding_key` of one band, from the frame's digest."""
    key = hashlib.blake2b(digest, digest_size=20)
    key.update(f"{which} {psf.center} {psf.values.shape} {psf.values.dtype}".encode())
    key.update(np.ascontiguousarray(psf.values).data)
    return key.digest()


class RecentPaddings:
    """The last few paddings :func:`extend_frame` estimated, by frame, PSF and grid.

    The benchmark restores each frame with several methods, and those on the same grid (for a
    one-row PSF: the same grid width; Wiener, Krishnan-Fergus and multi-image) need the same
    padding: it is estimated once.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self.entries: OrderedDict[bytes, AnyFloatArray] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, key: bytes) -> AnyFloatArray | None:
        with self.lock:
            found = self.entries.get(key)
            if found is not None:
                self.entries.move_to_end(key)
            return found

    def put(self, key: bytes, padding: AnyFloatArray) -> AnyFloatArray:
        """Keep ``padding`` (read-only from now on) under ``key``; returns it."""
        padding.flags.writeable = False  # shared by the frames that take it
        with self.lock:
            self.entries[key] = padding
            while len(self.entries) > self.size:
                self.entries.popitem(last=False)
        return padding


PADDINGS = RecentPaddings(size=32)


def _padding_key(frame: AnyFloatArray, psf: Psf, which: str) -> bytes:
    """A digest of the frame, the PSF and ``which`` padding on what grid."""
    digest = hashlib.blake2b(digest_size=20)
    digest.update(f"{which} {frame.shape} {frame.dtype} {psf.center} {psf.values.dtype}".encode())
    digest.update(np.ascontiguousarray(frame).data)
    digest.update(np.ascontiguousarray(psf.values).data)
    return digest.digest()


def unseen_padding(padded: AnyFloatArray, width: int, psf: Psf, iterations: int) -> AnyFloatArray:
    """``(H, Nx - width)``: the blurred unseen scene right of a frame's ``width`` columns.

    ``padded`` ``(H, Nx)`` is the frame with its padding's first guess. The strip is ``[last
    context columns | padding | first context columns | gap]``, the frame's columns observed,
    the padding and the gap not (module docstring).
    """
    image = padded[:, :width]
    columns = padded.shape[1] - width
    support = psf.shape[1]
    context = min(CONTEXT * support, width // 2)
    gap = support
    size = sfft.next_fast_len(2 * context + columns + gap, real=True)
    gap = size - 2 * context - columns
    start = float(np.mean(image)) + 1e-3  # a positive start for the multiplicative update
    strip = np.full((image.shape[0], size), start, dtype=image.dtype)
    strip[:, :context] = image[:, width - context :]
    strip[:, context : context + columns] = padded[:, width:]
    strip[:, context + columns : 2 * context + columns] = image[:, :context]
    observed = np.zeros(strip.shape, dtype=bool)
    observed[:, :context] = True
    observed[:, context + columns : 2 * context + columns] = True
    scene = richardson_lucy_grid([strip], [psf], iterations=iterations, eps=1e-7, observed=observed)
    blurred = irfft2(rfft2(scene) * transfer_function(psf, scene.shape), s=scene.shape)
    return blurred[:, context : context + columns].astype(image.dtype, copy=False)
