"""Foreground masks of a clip: background models, kornia preprocessing, morphological clean-up.

The character is separated from the background on the whole batched ``(F, C, H, W)`` clip at
once: a raw mask from the alpha channel or from the colour distance to a background model
(the clip's temporal median, a given image, a colour key, or the frame's border colour) cut at
Otsu's threshold, then opening (removes specks), closing (bridges small gaps), drawn outlines
sealed and their inside filled, and the largest connected component. Each frame must end with one
clear silhouette; frames that cannot are refused
by name.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError, warn

METHODS = ("auto", "alpha", "median", "background", "color_key")

# 'median' is judged to have failed when more than half of the frames keep fewer foreground pixels
# than this fraction of the frame (or than _EMPTY_MIN_PIXELS): the character did not move enough.
_EMPTY_FRACTION = 0.0025
_EMPTY_MIN_PIXELS = 16
# 'auto' takes the background to be plain (and uses the border colour, which works however
# little the character moves) when this fraction of the border pixels matches, in this fraction
# of the frames
_PLAIN_BORDER_FRACTION = 0.8
# the temporal median is taken over at most this many evenly spread frames: as good a background
# for a moving character, and it keeps long clips fast
_MEDIAN_MAX_FRAMES = 25
# bounds of the automatic (Otsu) threshold: above paper grain and sensor noise, below any ink
_AUTO_MIN, _AUTO_MAX = 0.04, 0.1
# the plain-border test of 'auto' with an automatic threshold uses this tolerance
_BORDER_TOLERANCE = 0.1
# a blob is a candidate character (for the ambiguity refusal) when it holds at least this fraction
# of the frame's foreground; a frame whose largest blob holds less has no character, only pieces
_CANDIDATE_FRACTION = 0.25
# gaps of a drawn outline up to 2 x this radius are sealed before its inside is filled
_SEAL_RADIUS = 6
_SPECK_PIXELS = 10
# a sealed gap between limbs is reopened when this fraction of it is new (see _open_transient_gaps), through a
# wall of at most this many pixels
# and holds at least _GAP_AREA of the silhouette (the pale inside of a hand that moved by its width is smaller)
_GAP_NEW, _GAP_WALL, _GAP_AREA = 0.7, 3, 0.015
# a cut that leaves less than this fraction of the silhouette in one piece splits it and is not made
_GAP_KEEP = 0.95
_INK_FRACTION = 0.5

# 4-connectivity in the image plane only, for scipy's 3D calls over the (F, H, W) stack: frames
# never connect to each other, so one call labels or fills every frame
_PLANE_CROSS = np.zeros((3, 3, 3), dtype=bool)
_PLANE_CROSS[1] = [[0, 1, 0], [1, 1, 1], [0, 1, 0]]
_PLANE_SQUARE = np.zeros((3, 3, 3), dtype=bool)
_PLANE_SQUARE[1] = True


def _frame_name(names: Optional[Sequence[str]], i: int) -> str:
    return f"{names[i]!s}" if names is not None else f"{i}"


def _split(images: torch.Tensor) -> Tuple[torch.Tensor, Optional[torch.Tensor]]:
    """Colour ``(F, 1 or 3, H, W)`` and alpha ``(F, 1, H, W)`` (None without an alpha channel)."""
    c = images.shape[1]
    if c in (2, 4):
        return images[:, : c - 1], images[:, c - 1:]
    return images, None


def _composite(colour: torch.Tensor, alpha: Optional[torch.Tensor]) -> torch.Tensor:
    """Colour over white where the frame is transparent (transparent pixels' colours are arbitrary)."""
    if alpha is None:
        return colour
    return colour * alpha + (1.0 - alpha)


def _blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0:
        return x
    import kornia
    half = max(1, int(math.ceil(2.0 * sigma)))  # 2 sigma holds 95 % of the mass: enough to denoise
    k = 2 * half + 1
    return kornia.filters.gaussian_blur2d(x, (k, k), (float(sigma), float(sigma)), border_type="replicate")


def _match_channels(a: torch.Tensor, b: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    if a.shape[1] == b.shape[1]:
        return a, b
    if a.shape[1] == 1:
        return a.expand(-1, b.shape[1], -1, -1), b
    return a, b.expand(-1, a.shape[1], -1, -1)


def _distance(colour: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """RMS over channels of the colour difference, ``(F, H, W)`` in [0, 1] (black vs white = 1)."""
    colour, background = _match_channels(colour, background)
    return (colour - background).square_().mean(dim=1).sqrt_()


def _border_colour(colour: torch.Tensor) -> torch.Tensor:
    """Per-frame background colour ``(F, C, 1, 1)``: the median of the frame's outermost pixels."""
    top, bottom = colour[:, :, 0, :], colour[:, :, -1, :]
    left, right = colour[:, :, 1:-1, 0], colour[:, :, 1:-1, -1]
    border = torch.cat([top, bottom, left, right], dim=2)  # (F, C, P)
    return border.median(dim=2).values[:, :, None, None]


def _plain_border(colour: torch.Tensor, threshold: float) -> bool:
    """Whether the clip's background looks plain: in most frames, most outermost pixels match
    the frame's border colour (a character may touch the border, a textured scene would not)."""
    top, bottom = colour[:, :, 0, :], colour[:, :, -1, :]
    left, right = colour[:, :, 1:-1, 0], colour[:, :, 1:-1, -1]
    border = torch.cat([top, bottom, left, right], dim=2)  # (F, C, P)
    med = border.median(dim=2, keepdim=True).values
    close = (border - med).square().mean(1).sqrt() <= threshold  # (F, P)
    return bool((close.float().mean(1) >= _PLAIN_BORDER_FRACTION).float().mean() >= _PLAIN_BORDER_FRACTION)


def _temporal_median(colour: torch.Tensor) -> torch.Tensor:
    """``(1, C, H, W)`` per-pixel median over (at most _MEDIAN_MAX_FRAMES evenly spread) frames."""
    f = colour.shape[0]
    if f > _MEDIAN_MAX_FRAMES:
        idx = torch.linspace(0, f - 1, _MEDIAN_MAX_FRAMES).round().long()
        colour = colour[idx]
        f = _MEDIAN_MAX_FRAMES
    # introselect (numpy's partition) is several times faster than torch.median's sort on CPU; for an
    # even count it gives the upper median
    arr = colour.numpy()
    return torch.from_numpy(np.partition(arr, f // 2, axis=0)[f // 2][None].copy())


# binary morphology on bool (F, H, W) stacks by shifted ORs: exact, and ~50x faster than
# kornia.morphology's unfold engine on CPU (see docs/frames-foreground-contours.md); outside
# the image never contributes (kornia's 'geodesic' border)

def _dilate_cross(m: torch.Tensor) -> torch.Tensor:
    out = m.clone()
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    out[:, :, 1:] |= m[:, :, :-1]
    out[:, :, :-1] |= m[:, :, 1:]
    return out


def _dilate_square(m: torch.Tensor) -> torch.Tensor:
    rows = m.clone()
    rows[:, :, 1:] |= m[:, :, :-1]
    rows[:, :, :-1] |= m[:, :, 1:]
    out = rows.clone()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def _dilate(m: torch.Tensor, radius: int) -> torch.Tensor:
    for i in range(radius):
        m = _dilate_cross(m) if i % 2 == 0 else _dilate_square(m)
    return m


def _erode(m: torch.Tensor, radius: int) -> torch.Tensor:
    return ~_dilate(~m, radius)


def structuring_element(radius: int) -> torch.Tensor:
    """The disc-like structuring element of the clean-up: ``(2r+1, 2r+1)`` float32 of 0/1.

    Radius r alternates r steps of a 3x3 cross and a 3x3 square (r=1: the cross, the digital
    disc of radius 1; r=2: the 5x5 square less its corners; larger: an octagon).
    """
    if isinstance(radius, bool) or not isinstance(radius, (int, np.integer)) or radius < 0:
        raise InputError(f"radius: expected an integer >= 0, got {radius!r}")
    size = 2 * int(radius) + 1
    seed = torch.zeros(1, size, size, dtype=torch.bool)
    seed[0, radius, radius] = True
    return _dilate(seed, int(radius))[0].float()


def binary_opening(masks: torch.Tensor, radius: int) -> torch.Tensor:
    """Erosion then dilation by :func:`structuring_element` ``(radius)``; ``(F, H, W)`` bool."""
    return _dilate(_erode(masks, radius), radius) if radius > 0 else masks


def binary_closing(masks: torch.Tensor, radius: int) -> torch.Tensor:
    """Dilation then erosion by :func:`structuring_element` ``(radius)``; ``(F, H, W)`` bool."""
    return _erode(_dilate(masks, radius), radius) if radius > 0 else masks


def _largest_components(masks: torch.Tensor, blob_ambiguity: float, names, origin=(0, 0)) -> torch.Tensor:
    """Keep each frame's largest 4-connected blob; refuse empty and ambiguous frames by name.

    ``origin``: ``(x, y)`` of ``masks``' first pixel in the frame (a crop), for the positions named."""
    from scipy import ndimage
    arr = masks.numpy()
    labels, n = ndimage.label(arr, structure=_PLANE_CROSS)
    f = arr.shape[0]
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    # each label lives in exactly one frame: the start of its bounding box along the frame axis
    frame_of = np.zeros(n + 1, dtype=np.int64)
    frame_of[1:] = [s[0].start for s in ndimage.find_objects(labels)]
    ids = np.arange(1, n + 1)
    order = ids[np.lexsort((-counts[1:], frame_of[1:]))]  # by frame, then by size, largest first
    first = np.ones(len(order), dtype=bool)
    first[1:] = frame_of[order[1:]] != frame_of[order[:-1]]
    best = np.zeros(f, dtype=np.int64)
    best[frame_of[order[first]]] = order[first]
    second = np.zeros(f, dtype=np.int64)
    nxt = np.flatnonzero(first) + 1
    nxt = nxt[nxt < len(order)]
    nxt = nxt[frame_of[order[nxt]] == frame_of[order[nxt - 1]]]
    second[frame_of[order[nxt]]] = order[nxt]
    a1, a2 = counts[best], np.where(second > 0, counts[second], 0)
    a1[best == 0] = 0
    empty = np.flatnonzero(best == 0)
    if len(empty):
        raise InputError(f"frame {_frame_name(names, int(empty[0]))}: no foreground left after clean-up, no "
                         f"character found ({len(empty)} frame(s) empty); check the foreground method and threshold")
    total = np.bincount(frame_of[1:], weights=counts[1:], minlength=f)
    pieces = np.bincount(frame_of[1:], minlength=f)
    scattered = np.flatnonzero(a1 < _CANDIDATE_FRACTION * total)
    if len(scattered):
        i = int(scattered[0])
        raise InputError(f"frame {_frame_name(names, i)}: no character found: the foreground is {int(pieces[i])} "
                         f"scattered pieces ({int(total[i])} pixels, the largest {int(a1[i])}); check the foreground "
                         f"method and threshold")
    bad = np.flatnonzero((second > 0) & (a2 >= blob_ambiguity * a1) & (a2 >= _CANDIDATE_FRACTION * total))
    if len(bad):
        i = int(bad[0])
        (y1, x1), (y2, x2) = [np.add(ndimage.center_of_mass(labels[i] == lab), origin[::-1])
                              for lab in (best[i], second[i])]
        raise InputError(f"frame {_frame_name(names, i)}: two equally large candidate characters ({int(a1[i])} "
                         f"and {int(a2[i])} pixels, at ({x1:.0f}, {y1:.0f}) and ({x2:.0f}, {y2:.0f}), ratio "
                         f"{a2[i] / a1[i]:.2f} >= blob_ambiguity {blob_ambiguity}); expected one character per frame")
    if n == f:  # one blob per frame already: nothing to drop
        return masks
    keep = np.zeros(n + 1, dtype=bool)
    keep[best] = True
    return torch.from_numpy(keep[labels])


def _seal_outlines(raw: torch.Tensor, closed: torch.Tensor) -> torch.Tensor:
    """``closed``, or for a clip of outline drawings its outlines sealed and filled.

    A pencil drawing on paper is an outline around a paper-coloured inside: only the strokes differ
    from the backdrop, and a gap of a few pixels in them leaves the inside connected to the outside,
    so filling holes finds nothing. Where the clip's ink (the raw mask) covers less than
    ``_INK_FRACTION`` of what its outlines enclose once gaps up to ``2 _SEAL_RADIUS`` pixels are
    closed (median over the frames), the clip is taken to be outline drawings and that sealed mask
    is used: it also fills notches narrower than the seal (between double-line arms, which is what
    makes them solid). A solid silhouette (ink over most of its inside) keeps ``closed``: the seal
    would fill the gaps between its limbs.
    """
    sealed = _fill_holes(binary_closing(_without_specks(raw), _SEAL_RADIUS))
    ink = raw.flatten(1).sum(1).double() / sealed.flatten(1).sum(1).clamp_min(1).double()
    if float(ink.median()) >= _INK_FRACTION:
        return closed
    return closed | sealed


def _without_specks(masks: torch.Tensor) -> torch.Tensor:
    """Drop pieces smaller than ``_SPECK_PIXELS``: a closing as wide as the seal's would chain noise
    specks into rings around background (a pencil line breaks into larger pieces, all kept)."""
    from scipy import ndimage
    arr = masks.numpy()
    labels, n = ndimage.label(arr, structure=_PLANE_SQUARE)  # 8-connected: a thin diagonal line is one piece
    if n == 0:
        return masks
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    keep = np.zeros(n + 1, dtype=bool)
    keep[1:] = counts[1:] >= _SPECK_PIXELS
    return torch.from_numpy(keep[labels])


def _fill_holes(masks: torch.Tensor) -> torch.Tensor:
    """Fill holes: background not 4-connected to the image border becomes foreground.

    One labelling of the background of the whole stack; several times faster than
    ``scipy.ndimage.binary_fill_holes``' iterated dilation on large frames, and the same result.
    """
    from scipy import ndimage
    background = ~masks.numpy()
    labels, n = ndimage.label(background, structure=_PLANE_CROSS)
    touches = np.zeros(n + 1, dtype=bool)
    for edge in (labels[:, 0, :], labels[:, -1, :], labels[:, :, 0], labels[:, :, -1]):
        touches[edge.ravel()] = True
    touches[0] = False  # label 0 is the foreground itself
    return torch.from_numpy(~touches[labels])


def _open_transient_gaps(filled: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
    """``filled`` with the background gaps that closing and hole filling sealed in one frame, while they were
    open background in the previous frame, opened again (frame after frame, so a gap stays open while it
    stays closed).

    Two limbs that come within a few pixels of each other (char5's neighbouring hands) are bridged, by the
    closing or by their anti-aliased edges, and the background between them and the body becomes a hole
    that is filled: the outer contour jumps across the gap and the tracker carries a hand across its arm
    (harness, char5, frames 22-26: 650-970 pixels filled). Such a gap in frame f is a piece of the
    silhouette's undetected pixels (not ``raw``: paper colour, or the closing's additions) that is almost
    all new (>= ``_GAP_NEW`` of it outside frame f-1's silhouette: a drawing's pale inside moves on by a
    sliver) and holds at least ``_GAP_AREA`` of the silhouette, at least 5 x 5 pixels thick somewhere. It is
    removed, and with it the wall of at most ``_GAP_WALL`` pixels between it and the outside where that wall
    is new too (the limbs' tips that just touched); a gap that this does not reopen stays filled, and a frame
    that the cut would split (less than ``_GAP_KEEP`` left in one piece) is left as it was. Frame 0 stays as filled."""
    from scipy import ndimage
    arr = filled.numpy().copy()
    ink = raw.numpy()
    for f in range(1, arr.shape[0]):
        new = arr[f] & ~ink[f] & ~arr[f - 1]
        if not ndimage.binary_erosion(new, iterations=2).any():
            continue
        pale, _ = ndimage.label(arr[f] & ~ink[f])
        sizes = np.bincount(pale.ravel())
        fresh = np.bincount(pale[new], minlength=len(sizes))
        thick = ndimage.binary_erosion(new, iterations=2)
        least = _GAP_AREA * np.count_nonzero(arr[f])
        gaps = [lab for lab in np.unique(pale[thick])
                if lab > 0 and fresh[lab] >= max(_GAP_NEW * sizes[lab], least)]
        if not gaps:
            continue
        gap = np.isin(pale, gaps)
        to_gap = ndimage.distance_transform_edt(~gap)
        to_out = ndimage.distance_transform_edt(arr[f])
        opened = arr[f] & ~(gap | ((to_gap + to_out <= _GAP_WALL + 1) & ~arr[f - 1]))
        # a gap whose wall was not new or too thick to cut stays filled (no hole is left in the silhouette)
        opened = _fill_holes(torch.from_numpy(opened[None])).numpy()[0]
        pieces, n = ndimage.label(opened)
        if n > 1 and np.bincount(pieces.ravel())[1:].max() < _GAP_KEEP * opened.sum():
            continue  # the cut would split the silhouette (a solid character's noisy inside): keep it whole
        arr[f] = opened  # (crumbs the cut leaves go with the largest-component step)
    return torch.from_numpy(arr)


def auto_threshold(dist: torch.Tensor) -> float:
    """Half of Otsu's threshold of a clip's colour distances (scikit-image, on at most 2^18 evenly
    strided pixels), kept within [_AUTO_MIN, _AUTO_MAX].

    Otsu's cut lies midway between the backdrop's and the character's distances; the edge pixels and
    faint strokes lie below it (measured: a red ellipse on a texture lost 8 % of its area at Otsu's
    0.22), so half of it is used, but not below 2.5 times the median distance (the backdrop's noise: measured,
    0.08 let a 5 % noise through), and at most 0.1 (the fixed default, right for clear contrasts): the
    automatic threshold only goes lower, for faint pencil lines on paper."""
    from skimage.filters import threshold_otsu

    flat = dist.reshape(-1)
    flat = flat[:: max(1, flat.numel() // (1 << 18))].numpy()
    if float(flat.max() - flat.min()) < 1e-6:
        return _AUTO_MAX
    noise = 2.5 * float(np.median(flat))  # most pixels are backdrop: its noise level, with a margin
    return float(min(max(0.5 * threshold_otsu(flat), noise, _AUTO_MIN), _AUTO_MAX))


def _raw_masks(rgb, alpha, method, background, color_key, threshold, blur_sigma, alpha_threshold):
    """Raw foreground ``(F, H, W)`` bool and the method actually used.

    ``rgb`` is the colour already composited over white where transparent. A colour pixel is
    foreground when its distance to the background exceeds the threshold both as it is (which
    keeps the boundary where it is: a blurred edge would grow the silhouette by about 1.3 blur
    sigmas) and after a Gaussian blur of the distance map (which rejects isolated noise).
    """
    if method == "alpha":
        # alpha is exact (anti-aliased edges are partial coverage): no blur, cut at half coverage
        return alpha[:, 0] > alpha_threshold, "alpha"
    if method == "background":
        bg_colour, bg_alpha = _split(background[None].to(rgb.dtype))
        bg = _composite(bg_colour, bg_alpha)
    elif method == "color_key":
        bg = torch.as_tensor(color_key, dtype=rgb.dtype).view(1, 3, 1, 1)
        if rgb.shape[1] == 1:  # gray frames: compare with the key's luma
            bg = (bg * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
    elif method == "border":
        bg = _border_colour(rgb)
    else:  # median: needs the character to move, so that each pixel shows background in most frames
        bg = _temporal_median(rgb)
    dist = _distance(rgb, bg)  # (F, H, W)
    if threshold is None:
        threshold = auto_threshold(dist)
    detected = dist > threshold
    if blur_sigma > 0:
        # one channel to blur instead of C: the same noise rejection for a third of the cost
        detected &= _blur(dist[:, None], blur_sigma)[:, 0] > threshold
    return detected, method


def _nearly_empty(masks: torch.Tensor) -> torch.Tensor:
    h, w = masks.shape[-2:]
    limit = max(_EMPTY_MIN_PIXELS, _EMPTY_FRACTION * h * w)
    return masks.flatten(1).sum(1) < limit


def foreground_masks(images, method: str = "auto", background=None, color_key=None, threshold: Optional[float] = None,
                     blur_sigma: float = 1.0, open_radius: int = 1, close_radius: int = 2, fill_holes: bool = True,
                     blob_ambiguity: float = 0.9, names: Optional[Sequence[str]] = None,
                     alpha_threshold: float = 0.5) -> torch.Tensor:
    """Foreground (character) masks of a clip, one clean silhouette per frame.

    Methods:
        * ``'alpha'``: alpha > ``alpha_threshold`` (default 0.5: half coverage, where an
          anti-aliased edge really lies; ``threshold`` is not used). Alpha is not blurred.
        * ``'median'``: the background is the clip's per-pixel temporal median (over at most 25
          evenly spread frames); a pixel is foreground where its colour distance to it exceeds
          ``threshold``. This needs the character to MOVE: each pixel must show background in
          more than half of the frames. When the median leaves most frames nearly empty (fewer
          than 0.25 % of the pixels), a :class:`RetargetWarning` is issued and each frame's
          border colour (the median of its outermost pixels) is used instead.
        * ``'background'``: colour distance to the given ``background`` image.
        * ``'color_key'``: colour distance to the RGB ``color_key``.
        * ``'auto'``: ``'alpha'`` when the frames have real transparency (some alpha < 1); else
          the border colour when the background is plain (in 80 % of the frames, 80 % of the
          outermost pixels lie within ``threshold`` of the frame's border colour) or for a
          single frame; else ``'median'`` (a textured, static scene). The border colour works
          however little the character moves; the median needs motion.

    The colour distance is the root-mean-square difference over the colour channels, in [0, 1]
    (black against white is 1). A pixel is foreground where it exceeds ``threshold`` both as it
    is, which keeps the silhouette's edge in place, and after a Gaussian blur of the distance
    map by ``blur_sigma`` pixels (kornia), which rejects isolated noise. Transparent pixels are composited over
    white for the colour methods. Without a ``threshold`` it is half of Otsu's threshold of the
    clip's colour distances, kept in [0.04, 0.1]: lower than 0.1 only for faint ink on paper.
    Clean-up then applies a binary opening (``open_radius``) and a closing
    (``close_radius``); in a clip of outline drawings (where the ink covers less than half of what
    its outlines enclose once gaps up to 12 px are sealed, a pencil drawing's paper-coloured inside)
    the sealed outlines are taken whole; then holes are filled and the largest 4-connected
    component is kept.

    Args:
        images: ``(F, C, H, W)`` float in [0, 1] (or uint8) with C = 1 (gray), 2 (gray + alpha),
            3 (RGB) or 4 (RGBA); ``(C, H, W)`` for a single frame; or a
            :class:`~torchretarget.io.frames.Clip` (its names and transparency are used).
        method: ``'auto'``, ``'alpha'``, ``'median'``, ``'background'`` or ``'color_key'``.
        background: ``(C, H, W)`` image of the empty scene, for ``'background'`` (see
            :func:`~torchretarget.io.images.load_image`).
        color_key: RGB triple in [0, 1] of the backdrop, for ``'color_key'``.
        threshold: colour distance above which a pixel is foreground, in [0, 1]; None: automatic (Otsu).
        blur_sigma: Gaussian blur in pixels before thresholding; 0 disables.
        open_radius: opening radius in pixels (removes specks); 0 disables.
        close_radius: closing radius in pixels (bridges small gaps); 0 disables.
        fill_holes: fill holes inside the silhouette.
        blob_ambiguity: refuse a frame whose second-largest blob has at least this fraction of
            the largest one's area.
        names: F frame names used in error messages (default: the frame indices).
        alpha_threshold: alpha above which a pixel is foreground for ``'alpha'``, in [0, 1].

    Returns:
        ``(F, H, W)`` bool masks (``(H, W)`` for a ``(C, H, W)`` input).

    Convention: ``mask[f, y, x]``, x right, y down, as the images.

    Raises:
        InputError: bad arguments; a frame with no character (no foreground, or only scattered
            pieces: the frame, their count and sizes are named); a frame with two equally large
            candidates (the frame, both areas and positions are named).

    Example:
        >>> clip = load_frames("walk/")  # doctest: +SKIP
        >>> masks = foreground_masks(clip, method="auto")  # doctest: +SKIP
    """
    has_alpha = None
    if hasattr(images, "images") and hasattr(images, "has_alpha"):  # a Clip
        if names is None:
            names = list(images.names)
        has_alpha = bool(images.has_alpha)
        images = images.images
    x = as_tensor(images, "images")
    unbatched = x.dim() == 3
    if unbatched:
        x = x[None]
    if x.dim() != 4 or x.shape[1] not in (1, 2, 3, 4):
        shape = tuple(x.shape[1:]) if unbatched else tuple(x.shape)
        raise InputError(f"images: expected shape FxCxHxW with C in 1..4, got {shape}")
    if x.shape[0] == 0 or x.shape[2] < 2 or x.shape[3] < 2:
        raise InputError(f"images: expected at least one frame of at least 2x2 pixels, got {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        x = x.float() / 255.0
    elif not x.is_floating_point():
        raise InputError(f"images: expected floats in [0, 1] or uint8, got dtype {x.dtype}")
    x = x.to(torch.float32).cpu()
    if not bool(torch.isfinite(x.sum())):  # one reduction; the full check only to say where
        check_finite(x, "images")
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    checked = [("blob_ambiguity", blob_ambiguity), ("alpha_threshold", alpha_threshold)]
    if threshold is not None:  # None: automatic
        checked.insert(0, ("threshold", threshold))
    for arg, value in checked:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 1.0:
            raise InputError(f"{arg}: expected a number in [0, 1], got {value!r}")
    if isinstance(blur_sigma, bool) or not isinstance(blur_sigma, (int, float)) or not blur_sigma >= 0:
        raise InputError(f"blur_sigma: expected a number >= 0, got {blur_sigma!r}")
    for arg, value in (("open_radius", open_radius), ("close_radius", close_radius)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise InputError(f"{arg}: expected an integer >= 0, got {value!r}")
    f, c, h, w = x.shape
    if names is not None:
        names = list(names)
        if len(names) != f:
            raise InputError(f"names: expected {f} names (one per frame), got {len(names)}")
    colour, alpha = _split(x)
    if has_alpha is None:
        has_alpha = alpha is not None and bool((alpha < 1.0 - 1e-3).any())
    if method == "alpha" and alpha is None:
        raise InputError(f"method 'alpha': images have no alpha channel (C={c}); use 'median', 'background' or "
                         f"'color_key'")
    if method == "background":
        if background is None:
            raise InputError("background: method 'background' needs a background image (C, H, W), got None")
        bg = as_tensor(background, "background")
        if bg.dtype == torch.uint8:
            bg = bg.float() / 255.0
        bg = bg.to(torch.float32).cpu()
        if bg.dim() != 3 or bg.shape[0] not in (1, 2, 3, 4) or tuple(bg.shape[1:]) != (h, w):
            raise InputError(f"background: expected shape Cx{h}x{w} (the frames' size) with C in 1..4, got "
                             f"{tuple(bg.shape)}")
        check_finite(bg, "background")
        background = bg
    if method == "color_key":
        if color_key is None:
            raise InputError("color_key: method 'color_key' needs an RGB triple in [0, 1], got None")
        key = as_tensor(color_key, "color_key").to(torch.float32).flatten()
        if key.numel() != 3 or not bool(((key >= 0) & (key <= 1)).all()):
            raise InputError(f"color_key: expected an RGB triple in [0, 1], got {color_key!r}")
        color_key = key
    if method == "auto":
        if has_alpha:
            method = "alpha"
        elif f == 1 or _plain_border(colour, _BORDER_TOLERANCE if threshold is None else float(threshold)):
            # no real transparency: colour as is
            method = "border"
        else:
            method = "median"

    # transparent pixels' colours are arbitrary: composite them over white (only when there are any)
    rgb = None if method == "alpha" else (_composite(colour, alpha) if has_alpha else colour)
    threshold = None if threshold is None else float(threshold)
    raw, used = _raw_masks(rgb, alpha, method, background, color_key, threshold, float(blur_sigma),
                           float(alpha_threshold))
    masks = binary_opening(raw, int(open_radius))
    if used == "median":
        empty = _nearly_empty(masks)
        if int(empty.sum()) * 2 > f:
            warn(f"foreground 'median': the clip's median background leaves {int(empty.sum())} of {f} "
                 f"frames nearly empty (the character moves too little); using each frame's border "
                 f"colour as background instead")
            raw, used = _raw_masks(rgb, alpha, "border", None, None, threshold, float(blur_sigma),
                                   float(alpha_threshold))
            masks = binary_opening(raw, int(open_radius))
    # the rest only sees the union bounding box of the clip's foreground (a character walking in
    # place fills a fraction of the frame); a margin of 2 r + 2 keeps every step exact
    box = _union_box(masks, 2 * max(int(close_radius), _SEAL_RADIUS) + 2)
    if box is not None:
        y0, y1, x0, x1 = box
        crop, raw = masks[:, y0:y1, x0:x1].contiguous(), raw[:, y0:y1, x0:x1].contiguous()
    else:
        crop = masks
    closed = binary_closing(crop, int(close_radius))
    if fill_holes:
        # sealed from the raw mask: the opening breaks pencil lines one or two pixels thin
        closed = _open_transient_gaps(_fill_holes(_seal_outlines(raw, closed)), raw)
    crop = _largest_components(closed, float(blob_ambiguity), names, (x0, y0) if box is not None else (0, 0))
    if box is not None:
        masks = torch.zeros((f, h, w), dtype=torch.bool)
        masks[:, y0:y1, x0:x1] = crop
    else:
        masks = crop
    return masks[0] if unbatched else masks


def _union_box(masks: torch.Tensor, margin: int):
    """``(y0, y1, x0, x1)`` of all frames' foreground grown by ``margin``; None when empty or whole."""
    union = masks.any(0)
    rows = torch.nonzero(union.any(1)).flatten()
    cols = torch.nonzero(union.any(0)).flatten()
    if len(rows) == 0:
        return None
    h, w = union.shape
    y0, y1 = max(0, int(rows[0]) - margin), min(h, int(rows[-1]) + 1 + margin)
    x0, x1 = max(0, int(cols[0]) - margin), min(w, int(cols[-1]) + 1 + margin)
    if (y0, y1, x0, x1) == (0, h, 0, w):
        return None
    return y0, y1, x0, x1


def foreground_stats(masks) -> Dict[str, torch.Tensor]:
    """Per-frame statistics of masks, for metrics.

    Args:
        masks: ``(F, H, W)`` bool masks.

    Returns:
        A dict of tensors: ``area`` ``(F,)`` int64 pixel counts; ``fraction`` ``(F,)`` area over
        H*W; ``centroid`` ``(F, 2)`` (x, y) mean pixel position; ``bbox`` ``(F, 4)``
        (x_min, y_min, x_max, y_max) of pixel centres (NaN for empty frames, inclusive bounds).

    Convention: pixel coordinates, x right, y down, pixel centres at integers.
    """
    m = as_tensor(masks, "masks")
    if m.dim() != 3:
        raise InputError(f"masks: expected shape FxHxW, got {tuple(m.shape)}")
    m = m.bool().cpu()
    f, h, w = m.shape
    area = m.flatten(1).sum(1)
    ys = torch.arange(h, dtype=torch.float64)
    xs = torch.arange(w, dtype=torch.float64)
    rows = m.any(2)  # (F, H)
    cols = m.any(1)  # (F, W)
    safe = area.clamp_min(1).to(torch.float64)
    cx = (m.sum(1).to(torch.float64) * xs).sum(1) / safe
    cy = (m.sum(2).to(torch.float64) * ys).sum(1) / safe
    inf = torch.tensor(float("inf"), dtype=torch.float64)
    x_min = torch.where(cols, xs, inf).amin(1)
    x_max = torch.where(cols, xs, -inf).amax(1)
    y_min = torch.where(rows, ys, inf).amin(1)
    y_max = torch.where(rows, ys, -inf).amax(1)
    bbox = torch.stack([x_min, y_min, x_max, y_max], 1)
    centroid = torch.stack([cx, cy], 1)
    empty = area == 0
    bbox[empty] = float("nan")
    centroid[empty] = float("nan")
    return {"area": area.to(torch.int64), "fraction": area.to(torch.float64) / float(h * w),
            "centroid": centroid.to(torch.float32), "bbox": bbox.to(torch.float32)}
