"""Masked normalised cross-correlation of many templates over one image, by shared spectra.

The localiser matches five to a dozen masked templates on each pyramid level of a crop.
OpenCV's masked ``matchTemplate(TM_CCOEFF_NORMED)`` transforms the image anew for every
template; here the image's spectra (of its grey levels and their squares) are taken once
per level and each template costs three spectrum products and inverse transforms. A
template asked for with its four halves (an object a hand may half hide) costs the transforms
of three masks (its lower, upper and right half): the whole is lower plus upper and the left
is the whole less the right, by linearity.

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
class _Member:
    """One mask of a :class:`MaskedTemplate`, as a signed sum of its pieces, with the
    template's statistics under it: pixel count ``n``, ``mean`` and ``energy`` (the sum of
    the squared mean-centred values)."""

    signs: tuple[int, ...]
    n: float
    mean: float
    energy: float


@dataclass(frozen=True, slots=True)
class MaskedTemplate:
    """A grey template prepared for :meth:`ImageSpectra.ncc`: the 0/1 masks (``pieces``)
    whose correlations are computed, and the masks wanted (``members``, the whole mask
    first), each a signed sum of pieces.

    Correlation is linear in the kernel, so a member's window sums are sums of its pieces':
    the whole mask and its four halves (:meth:`with_halves`) cost three pieces' transforms,
    not five masks'."""

    template: np.ndarray
    pieces: tuple[np.ndarray, ...]
    #: Each piece's template values, mean-centred under the piece and multiplied by it, and
    #: that mean.
    centred: tuple[np.ndarray, ...]
    means: tuple[float, ...]
    members: tuple[_Member, ...]

    @classmethod
    def of(cls, template: np.ndarray, mask: np.ndarray) -> MaskedTemplate:
        """The template under ``mask`` (non-zero = in), one member."""
        t, m = cls._check(template, mask)
        return cls._build(t, (m,), ((1,),))

    @classmethod
    def with_halves(cls, template: np.ndarray, mask: np.ndarray) -> MaskedTemplate:
        """The template under ``mask`` and under its lower, upper, right and left halves
        (members in that order after the whole), for objects that a hand may half hide."""
        t, m = cls._check(template, mask)
        th, tw = m.shape
        lower, upper, right = m.copy(), m.copy(), m.copy()
        lower[: th // 2] = 0
        upper[th // 2 :] = 0
        right[:, : tw // 2] = 0
        # whole = lower + upper; left = whole - right.
        return cls._build(t, (lower, upper, right), ((1, 1, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, -1)))

    @classmethod
    def _build(
        cls, t: np.ndarray, pieces: tuple[np.ndarray, ...], signs: tuple[tuple[int, ...], ...]
    ) -> MaskedTemplate:
        own = [cls._member(t, p, ()) for p in pieces]
        # A member's mask: its pieces' signed sum (np.tensordot keeps it an array).
        members = tuple(cls._member(t, np.tensordot(np.array(sg, np.float64), pieces, axes=1), sg) for sg in signs)
        centred = tuple((t - m.mean) * p for m, p in zip(own, pieces, strict=True))
        return cls(t, pieces, centred, tuple(m.mean for m in own), members)

    @staticmethod
    def _check(template: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if template.shape != mask.shape or template.ndim != 2:
            raise ValueError(f"template {template.shape} and mask {mask.shape} must be the same 2-D shape")
        return template.astype(np.float64), (mask > 0).astype(np.float64)

    @staticmethod
    def _member(t: np.ndarray, m: np.ndarray, signs: tuple[int, ...]) -> _Member:
        n = float(m.sum())
        mean = float((t * m).sum()) / max(n, 1.0)
        centred = (t - mean) * m
        return _Member(signs, n, mean, float((centred * centred).sum()))

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.template.shape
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
        """The masked normalised cross-correlation (module docstring) of the template's
        whole mask at every window inside the image: float32, (H - th + 1) x (W - tw + 1)."""
        return self.ncc_members(template)[0]

    def ncc_members(self, template: MaskedTemplate) -> list[np.ndarray]:
        """:meth:`ncc` of every member mask of ``template``, in its order."""
        import cv2

        th, tw = template.shape
        oh, ow = self.height - th + 1, self.width - tw + 1
        if oh < 1 or ow < 1:
            raise ValueError(f"template {template.shape} larger than the image {(self.height, self.width)}")

        def correlate(image: np.ndarray, spectrum: np.ndarray) -> np.ndarray:
            product = cv2.mulSpectrums(image, spectrum, 0, conjB=True)
            flags = cv2.DFT_INVERSE | cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT
            return cv2.dft(product, flags=flags, nonzeroRows=oh)[:oh, :ow]

        # Per piece: the window sums of the image and of its squares under the piece, and the
        # correlation with the piece's centred template. Only the kernel's first th rows are
        # non-zero: the row pass skips the others.
        kernel = np.zeros(self._size, np.float64)
        sums, squares, products = [], [], []
        for piece, centred in zip(template.pieces, template.centred, strict=True):
            kernel[:th, :tw] = piece
            spectrum = cv2.dft(kernel, nonzeroRows=th)
            sums.append(correlate(self._image, spectrum))
            squares.append(correlate(self._squares, spectrum))
            kernel[:th, :tw] = centred
            products.append(correlate(self._image, cv2.dft(kernel, nonzeroRows=th)))
        out = []
        for member in template.members:
            result = np.zeros((oh, ow), np.float32)
            out.append(result)
            if member.energy <= FLAT_VARIANCE * member.n:
                continue  # a flat template matches nothing
            total, square, num = (_signed_sum(member.signs, parts) for parts in (sums, squares, products))
            # sum(T'*I') for the member's T' = M * (T - mean): its pieces' centred correlations,
            # each corrected by (piece mean - member mean) * the piece's window sums (nothing
            # to correct for a member that is one piece).
            for sign, mean, part in zip(member.signs, template.means, sums, strict=True):
                if sign and mean != member.mean:
                    num = num + (sign * (mean - member.mean)) * part
            variance = np.multiply(total, total)
            variance /= max(member.n, 1.0)
            np.subtract(square, variance, out=variance)
            ok = variance > FLAT_VARIANCE * member.n
            np.maximum(variance, 0.0, out=variance)
            variance *= member.energy
            np.sqrt(variance, out=variance)
            np.divide(num, variance, out=result, where=ok, casting="same_kind")
        return out


def _signed_sum(signs: tuple[int, ...], parts: list[np.ndarray]) -> np.ndarray:
    """sum(sign * part): the part itself for a single +1 (no copy)."""
    used = [(s, p) for s, p in zip(signs, parts, strict=True) if s]
    if len(used) == 1 and used[0][0] == 1:
        return used[0][1]
    total = np.zeros_like(used[0][1])
    for s, p in used:
        if s > 0:
            total += p
        else:
            total -= p
    return total


__all__ = ["FLAT_VARIANCE", "ImageSpectra", "MaskedTemplate"]
