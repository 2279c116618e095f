"""Masked normalised cross-correlation of many templates over one image, by shared spectra.

The localiser matches five to a dozen masked templates on each pyramid level of a crop.
OpenCV's masked ``matchTemplate(TM_CCOEFF_NORMED)`` transforms the image anew for every
template; here the image's spectra (of its grey levels and their squares) are taken once
per level and each template costs three spectrum products and inverse transforms.

It computes the same quantity as OpenCV (for a 0/1 mask ``M`` over a window ``W`` of the
image, with ``n = sum(M)``)::

    T' = M * (T - sum(M*T)/n)          I' = M * (W - sum(M*W)/n)
    R  = sum(T' * I') / sqrt(sum(T'^2) * sum(I'^2))

using ``sum(T'*I') = corr(W, T')`` (``T'`` sums to 0) and
``sum(I'^2) = corr(W^2, M) - corr(W, M)^2 / n``, in float64 so that the variance does not
cancel away. A window (or template) whose grey levels under the mask are flat has no
correlation: 0 there, where OpenCV divides by zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Below this variance (grey levels squared, per masked pixel: a standard deviation of 0.001
#: levels) a window is flat: its correlation is rounding noise, not a match.
FLAT_VARIANCE = 1e-6


@dataclass(frozen=True, slots=True)
class MaskedTemplate:
    """A template prepared for :meth:`ImageSpectra.ncc`: its 0/1 ``mask``, the template
    mean-centred under the mask and multiplied by it (``centred``), the mask's pixel count
    ``n`` and ``energy`` = sum(centred^2)."""

    mask: np.ndarray
    centred: np.ndarray
    n: float
    energy: float

    @classmethod
    def of(cls, template: np.ndarray, mask: np.ndarray) -> MaskedTemplate:
        if template.shape != mask.shape or template.ndim != 2:
            raise ValueError(f"template {template.shape} and mask {mask.shape} must be the same 2-D shape")
        m = (mask > 0).astype(np.float64)
        n = float(m.sum())
        t = template.astype(np.float64)
        centred = (t - (t * m).sum() / max(n, 1.0)) * m
        return cls(m, centred, n, float((centred * centred).sum()))

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.mask.shape
        return h, w


class ImageSpectra:
    """The spectra of one grey image, shared by every template matched on it."""

    def __init__(self, image: np.ndarray) -> None:
        import cv2

        if image.ndim != 2:
            raise ValueError(f"a grey image is needed, got shape {image.shape}")
        self.height, self.width = image.shape
        # Circular correlation on a zero-padded grid at least the image's size is exact on
        # the windows that lie inside the image (the only ones returned). Real transforms,
        # spectra packed as OpenCV's CCS (half the work of complex ones).
        self._size = (cv2.getOptimalDFTSize(self.height), cv2.getOptimalDFTSize(self.width))
        grid = np.zeros(self._size, np.float64)
        grid[: self.height, : self.width] = image
        self._image = cv2.dft(grid)
        self._squares = cv2.dft(grid * grid)

    def ncc(self, template: MaskedTemplate) -> np.ndarray:
        """The masked normalised cross-correlation (module docstring) at every window inside
        the image: float32, (H - th + 1) x (W - tw + 1)."""
        import cv2

        th, tw = template.shape
        oh, ow = self.height - th + 1, self.width - tw + 1
        if oh < 1 or ow < 1:
            raise ValueError(f"template {template.shape} larger than the image {(self.height, self.width)}")
        out = np.zeros((oh, ow), np.float32)
        if template.energy <= FLAT_VARIANCE * template.n:
            return out  # a flat template matches nothing
        kernel = np.zeros(self._size, np.float64)
        # Only the kernel's first th rows are non-zero: the row pass skips the others.
        kernel[:th, :tw] = template.mask
        mask_spectrum = cv2.dft(kernel, nonzeroRows=th)
        kernel[:th, :tw] = template.centred
        centred_spectrum = cv2.dft(kernel, nonzeroRows=th)

        def correlate(image: np.ndarray, spectrum: np.ndarray) -> np.ndarray:
            product = cv2.mulSpectrums(image, spectrum, 0, conjB=True)
            flags = cv2.DFT_INVERSE | cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT
            return cv2.dft(product, flags=flags, nonzeroRows=oh)[:oh, :ow]

        num = correlate(self._image, centred_spectrum)
        sums = correlate(self._image, mask_spectrum)
        variance = correlate(self._squares, mask_spectrum) - sums * sums / max(template.n, 1.0)
        ok = variance > FLAT_VARIANCE * template.n
        np.divide(num, np.sqrt(np.maximum(variance, 0.0) * template.energy), out=out, where=ok, casting="same_kind")
        return out


__all__ = ["FLAT_VARIANCE", "ImageSpectra", "MaskedTemplate"]
