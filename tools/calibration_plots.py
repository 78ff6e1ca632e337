"""Pictures of a calibration: where in the image the target's corners were seen.

Matplotlib with the Agg backend, as :mod:`lbds.tools.plots`; every function writes one file.
"""

from pathlib import Path

import numpy as np
from matplotlib.patches import Rectangle

from lbds.schemas.arrays import FloatArray
from lbds.tools.plots import plt, save_figure


def coverage_plot(
    image_points: FloatArray,
    image_size: tuple[int, int],
    out: Path,
    *,
    title: str,
    option: str = "--coverage",
) -> Path:
    """The used corners over the image rectangle: a hexagon-binned count (log colour scale).

    Parts of the image without corners are where the lens's distortion is least constrained.

    Args:
        image_points: (M, 2) pixel (x, y) of every corner the calibration used.
        image_size: (width, height) pixels.
        out: the image to write (.png, .svg, .pdf).
        title: the figure's title.
        option: the command-line option that named ``out``, for messages.

    Raises:
        OutputError: ``out`` cannot be written or has an unknown format.
    """
    W, H = image_size  # noqa: N806
    points = np.asarray(image_points, dtype=np.float64).reshape(-1, 2)
    fig, ax = plt.subplots(figsize=(7.0, 5.6 * H / W + 1.2))
    cells = max(8, min(60, int(np.sqrt(points.shape[0] / 3) + 1)))
    hexes = ax.hexbin(
        points[:, 0], points[:, 1], gridsize=cells, extent=(0, W, 0, H), bins="log",
        cmap="viridis", mincnt=1,
    )  # fmt: skip
    fig.colorbar(hexes, ax=ax, label="corners per cell", shrink=0.8)
    ax.add_patch(Rectangle((-0.5, -0.5), W, H, fill=False, edgecolor="black", linewidth=1.2))
    ax.set_xlim(-0.03 * W, 1.03 * W)
    ax.set_ylim(1.03 * H, -0.03 * H)  # image rows grow downwards
    ax.set_aspect("equal")
    ax.set_xlabel("x [px]")
    ax.set_ylabel("y [px]")
    ax.set_title(f"{title}\n{points.shape[0]} corners in a {W}×{H} image", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out, option=option)
    return out
