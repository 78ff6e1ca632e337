"""Non-blind motion deblurring: Wiener, Richardson-Lucy, Krishnan-Fergus and multi-image.

Every function here takes the blurred frame(s) and the PSF(s) and returns the restored image;
there is no I/O. The methods are the ones compared in the thesis's chapter 5::

    import math

    from lbds.dataset.psf import linear_psf
    from lbds.tools.restoration import blur, krishnan_fergus

    psf = linear_psf(30.0, math.radians(30.0))  # the kernel convention of the splits
    restored = krishnan_fergus(blur(sharp, psf), psf)

* :func:`wiener` -- eq. 1.2 with a constant noise-to-signal ratio.
* :func:`richardson_lucy` -- eq. 1.1, with precomputed real FFTs (``scipy.fft``, all cores).
* :func:`krishnan_fergus` -- Krishnan & Fergus (NIPS 2009), "Fast image deconvolution using
  hyper-Laplacian priors": half-quadratic splitting with the beta continuation.
* :func:`multi_image` -- the thesis's multi-image deblurring (§2.2, eqs 2.12-2.18) and a
  regularised (multi-frame Wiener) variant.
* :func:`spatially_varying` / :func:`spatially_varying_multi` -- the above under a PSF grid's
  spatially varying blur, on one global model of it (:mod:`~lbds.tools.restoration.varying`:
  :func:`richardson_lucy_varying`, :func:`wiener_varying`, :func:`krishnan_fergus_varying`,
  :func:`multi_image_varying`): the filter flow ``H f = Σ_r h_r ⊗ (w_r · f)`` for
  Richardson-Lucy, each cell's filter on its region for the others, computed cell by cell in
  batched FFTs (:mod:`~lbds.tools.restoration.filter_flow`); with one kernel everywhere each is
  the uniform method. A callable method runs on independent overlapping tiles (:func:`tiled`).
* :func:`blur` -- the forward model the methods invert, to make test frames.
* :mod:`~lbds.tools.restoration.registration` -- registration of a multi-image partner frame
  (translation from corners, rotation from the gyro).

Modules: ``inputs`` (image and PSF checks, per-channel dispatch), ``fft`` (the real-FFT engine,
padding, transfer functions, the filter cache), ``boundary`` (the padding of ``"pad"``),
``forward``, ``wiener``, ``richardson_lucy``,
``krishnan_fergus``, ``multi_image``, ``filter_flow``, ``varying``, ``tiling``,
``registration``; as
attributes of the package
``wiener``, ``richardson_lucy``, ``krishnan_fergus`` and ``multi_image`` are the functions, so
reach a module's other names by its full path (``from lbds.tools.restoration.krishnan_fergus
import hyper_laplacian_shrinkage``). PSFs come from the split
(``psf/kernels``) or from :mod:`lbds.dataset.psf` (e.g. :func:`lbds.dataset.psf.linear_psf`),
whose kernel convention (below) is the one used here.

Conventions shared by all functions:

* **Images.** ``(H, W)`` grey or ``(H, W, C)`` (each channel is deblurred independently).
  ``float32`` and ``float64`` inputs keep their dtype and are processed in that precision
  (``float32`` is computed with ``complex64`` FFTs). Integer and boolean inputs are converted to
  ``float32`` in ``[0, 1]`` (divided by the dtype's maximum, e.g. 255 for ``uint8``); ``float16``
  becomes ``float32``. Float images are expected in ``[0, 1]`` (the default regularisation weights
  assume it). Results are not clipped: ringing may leave values slightly outside ``[0, 1]``.
* **PSFs.** ``(kh, kw)`` arrays, non-negative (eq. 2.5); each is normalised to sum to 1 (eq. 2.7).
  The kernel centre is the pixel ``(kh // 2, kw // 2)`` (MATLAB ``psf2otf`` convention); for odd
  sizes that is the middle pixel. The PSF is zero-padded to the FFT size and circularly shifted so
  that this centre lands at ``(0, 0)``, so the result is not translated.
* **Blur model.** ``g = h ⊗ f + n`` (eq. 2.4), a true convolution.
* **Boundaries** (``boundary=``). FFT deconvolution assumes a periodic image; the frame's borders
  are not periodic, and the blur near them mixed in scene the frame never saw. ``"pad"``
  (default) pads every axis along which the PSF's support extends by twice the support's size
  (then up to a fast FFT length; :func:`krishnan_fergus` pads both axes by at least 16 px
  because its gradient prior couples both; :func:`richardson_lucy` by one support size) and
  fills the padding with the blur of the scene the frame did not see
  (:mod:`~lbds.tools.restoration.boundary`: a short Richardson-Lucy estimate of that scene, with
  only the frame's pixels in its likelihood, Bertero & Boccacci 2005). Every border is treated
  alike; in ``bench/deblur_borders.py`` (512 × 512 frames cut from blurred photos, 15-30 px
  blur) the outer 16 px lose a median 2.4 (Wiener), 3.2 (R-L) and 5.0 dB (Krishnan-Fergus)
  against the same pixels restored with their real surroundings, where the
  former padding lost 7.1, 7.5 and 13.6 dB. That padding, a *symmetric reflection cross-faded
  by a raised cosine* from the bottom/right edge into the top/left edge, is ``"reflect"``
  (faster: no estimate). ``"periodic"`` uses the frame as it is (exact when the blur really was
  circular, e.g. synthetic data and tests). The padding is cropped off afterwards.
* **Speed.** ``scipy.fft`` on all cores in the input's precision; the PSF's transform is computed
  once per call. PSFs are cropped to their support first (keeping their centre), so a horizontal
  line PSF costs no vertical padding, and :func:`richardson_lucy` then uses row-wise 1-D FFTs.
  :func:`set_fft_threads` sets the FFTs' threads, as the environment variable ``LBDS_THREADS``
  does at import (one per Dask worker in ``lbds bench`` unless ``--threads``).
"""

from lbds.tools.restoration import registration
from lbds.tools.restoration.fft import clear_filter_cache, psf_to_otf
from lbds.tools.restoration.fft import set_threads as set_fft_threads
from lbds.tools.restoration.forward import blur
from lbds.tools.restoration.inputs import Boundary
from lbds.tools.restoration.krishnan_fergus import krishnan_fergus
from lbds.tools.restoration.multi_image import multi_image
from lbds.tools.restoration.richardson_lucy import richardson_lucy
from lbds.tools.restoration.tiling import (
    DeblurFn,
    spatially_varying,
    spatially_varying_multi,
    tiled,
)
from lbds.tools.restoration.varying import (
    krishnan_fergus_varying,
    multi_image_varying,
    richardson_lucy_varying,
    wiener_varying,
)
from lbds.tools.restoration.wiener import wiener

__all__ = [
    "Boundary",
    "DeblurFn",
    "blur",
    "clear_filter_cache",
    "krishnan_fergus",
    "krishnan_fergus_varying",
    "multi_image",
    "multi_image_varying",
    "psf_to_otf",
    "registration",
    "richardson_lucy",
    "richardson_lucy_varying",
    "set_fft_threads",
    "spatially_varying",
    "spatially_varying_multi",
    "tiled",
    "wiener",
    "wiener_varying",
]
