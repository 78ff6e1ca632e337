"""A PyTorch ``Dataset`` over an lbds split (torch is not a dependency of lbds; install it).

    from torch.utils.data import DataLoader
    from torch_dataset import SplitDataset

    data = SplitDataset("Sp05.h5")
    loader = DataLoader(data, batch_size=4, shuffle=True, num_workers=2, collate_fn=collate)

Each item is a dict: ``blurred`` (C, H, W) float32 in [0, 1], ``sharp`` the same or absent where
the split has no reference (the robot's recorded sequences), ``psf`` (Gy, Gx, kh, kw) float32,
``psf_centers`` (Gy, Gx, 2), ``corners`` (M, 2) pixel (x, y) (M differs per frame: :func:`collate`
keeps them as a list), ``t_exposure`` (2,) s, ``blur_px``, ``sequence``, ``index``.

The split is read through ``lbds.dataset.split.open_split``, which opens the HDF5 file lazily in
each worker process (a ``Split`` pickles as its path), so ``num_workers > 0`` works.
"""

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from lbds.dataset.split import open_split


class SplitDataset(Dataset):  # type: ignore[type-arg]
    """Every frame of every sequence of one split, in stored order."""

    def __init__(self, path: str) -> None:
        self.split = open_split(path)
        self.sequences = self.split.sequences
        self.index = [(name, i) for name, seq in self.sequences.items() for i in range(len(seq))]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: int) -> dict[str, Any]:
        name, i = self.index[item]
        frame = self.sequences[name][i]
        out: dict[str, Any] = {
            "blurred": _image(frame.blurred),
            "psf": torch.from_numpy(np.ascontiguousarray(frame.psf)),
            "psf_centers": torch.from_numpy(np.asarray(frame.psf_centers, dtype=np.float32)),
            "corners": torch.from_numpy(np.asarray(frame.corners, dtype=np.float32)),
            "t_exposure": torch.from_numpy(np.asarray(frame.t_exposure)),
            "blur_px": frame.blur_px,
            "sequence": name,
            "index": i,
        }
        if frame.sharp is not None:
            out["sharp"] = _image(frame.sharp)
        return out


def _image(image: np.ndarray) -> torch.Tensor:
    """(H, W) or (H, W, 3) uint8 → (C, H, W) float32 in [0, 1]."""
    array = image[None] if image.ndim == 2 else np.moveaxis(image, -1, 0)
    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32) / 255.0)


def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack what has one shape per batch; keep corners, names and indices as lists."""
    out: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        if key == "blur_px":
            out[key] = torch.tensor(values)
        elif key == "corners" or not isinstance(values[0], torch.Tensor):
            out[key] = values
        else:
            out[key] = torch.stack(values)
    return out
