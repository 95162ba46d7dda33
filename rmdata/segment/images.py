"""Support images and masks as files and arrays: decode, encode, and the checks a mask must pass.

Two rules, kept apart on purpose. A mask *stored* in the database must already be exact (8-bit, one channel, only 0
and 255, at least one 255, its image's size): ``stored_mask_problems`` reports anything else, because the database
is the reference the segmenter learns from and a stray grey pixel there is a bug to see, not to round away. A mask
*offered* to the database (``as_binary_mask``, ``grey_mask_from_file``) may be grey: it is thresholded at 127
(values above 127 are the part), the usual convention for anti-aliased masks drawn in an editor; a colour mask is
refused, since no threshold says which colour is the part.

Problems are returned as lists of strings (one line each) so that callers can report all of them at once. cv2 is
imported inside the functions: importing this module stays cheap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

MASK_THRESHOLD = 127  # a grey mask offered to the database: values above this are the part


def _decode(path: Path, flags: int) -> tuple[np.ndarray | None, list[str]]:
    import cv2

    # np.fromfile + imdecode rather than imread: imread cannot open non-ASCII paths on every platform.
    try:
        data = np.fromfile(path, np.uint8)
    except FileNotFoundError:
        return None, [f"{path.name}: missing"]
    except OSError as e:
        return None, [f"{path.name}: cannot be read ({e.strerror})"]
    decoded = cv2.imdecode(data, flags) if data.size else None
    return decoded, [] if decoded is not None else [f"{path.name}: not a readable image"]


def read_rgb(path: Path) -> tuple[np.ndarray | None, list[str]]:
    """An image file as 8-bit RGB (H, W, 3): grey images are expanded, alpha dropped, 16-bit scaled to 8."""
    import cv2

    bgr, problems = _decode(path, cv2.IMREAD_COLOR)
    return (None if bgr is None else np.ascontiguousarray(bgr[..., ::-1])), problems


def read_stored_mask(path: Path) -> tuple[np.ndarray | None, list[str]]:
    """A mask file exactly as stored (no conversion), for ``stored_mask_problems`` to judge."""
    import cv2

    return _decode(path, cv2.IMREAD_UNCHANGED)


def stored_mask_problems(mask: np.ndarray, shape: tuple[int, int], name: str) -> list[str]:
    """What keeps a stored mask from being a valid support mask for an image of ``shape`` (height, width)."""
    problems = []
    if mask.ndim != 2:
        problems.append(f"{name}: mask has {mask.shape[2]} channels, a mask has one")
    if mask.dtype != np.uint8:
        problems.append(f"{name}: mask is {mask.dtype}, a mask is 8-bit")
    if mask.shape[:2] != tuple(shape):
        problems.append(f"{name}: mask is {mask.shape[1]}x{mask.shape[0]}, its image is {shape[1]}x{shape[0]}")
    if problems:
        return problems
    stray = (mask != 0) & (mask != 255)
    if stray.any():
        values = np.unique(mask[stray])
        shown = ", ".join(str(v) for v in values[:5]) + (", ..." if values.size > 5 else "")
        problems.append(f"{name}: mask is not binary: {int(stray.sum())} pixels are neither 0 nor 255 ({shown})")
    elif not mask.any():
        problems.append(f"{name}: mask is empty (no pixel is 255)")
    return problems


def rgb_problems(rgb: np.ndarray) -> list[str]:
    """What keeps an array from being a support image: 8-bit RGB, (H, W, 3), non-empty."""
    if not isinstance(rgb, np.ndarray):
        return [f"image is a {type(rgb).__name__}, not a numpy array"]
    problems = []
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        problems.append(f"image has shape {rgb.shape}, an RGB image is (H, W, 3)")
    elif rgb.shape[0] == 0 or rgb.shape[1] == 0:
        problems.append(f"image has shape {rgb.shape}: it holds no pixel")
    if rgb.dtype != np.uint8:
        problems.append(f"image is {rgb.dtype}, an RGB image is uint8")
    return problems


def as_binary_mask(mask: np.ndarray) -> tuple[np.ndarray | None, list[str]]:
    """An offered mask as a boolean (H, W) array: bool as it is; uint8 thresholded (> 127 is the part); (H, W, 1)
    squeezed. Anything else (floats, 16-bit, several channels) is refused rather than guessed at."""
    if not isinstance(mask, np.ndarray):
        return None, [f"mask is a {type(mask).__name__}, not a numpy array"]
    if mask.ndim == 3 and mask.shape[2] == 1:
        mask = mask[..., 0]
    if mask.ndim != 2:
        return None, [f"mask has shape {mask.shape}, a mask is (H, W)"]
    if mask.dtype == np.bool_:
        binary = mask.copy()
    elif mask.dtype == np.uint8:
        binary = mask > MASK_THRESHOLD
    else:
        return None, [f"mask is {mask.dtype}: pass bool, or uint8 grey (thresholded at {MASK_THRESHOLD})"]
    if not binary.any():
        return binary, [f"mask is empty: no pixel is part of the part (uint8 masks are thresholded at "
                        f"{MASK_THRESHOLD})"]
    return binary, []


def grey_mask_from_file(path: Path) -> tuple[np.ndarray | None, list[str]]:
    """A mask file as an (H, W) array for ``as_binary_mask``: one channel as it is; several channels only where R, G
    and B agree (a grey mask saved as RGB; alpha is ignored); colour or 16-bit masks refused."""
    mask, problems = read_stored_mask(path)
    if mask is None:
        return None, problems
    if mask.dtype != np.uint8:
        return None, [f"{path.name}: mask is {mask.dtype}; save it as an 8-bit grey image (0 and 255)"]
    if mask.ndim == 3:
        colour = mask[..., :3]
        if (colour != colour[..., :1]).any():
            return None, [f"{path.name}: a colour mask (R, G, B differ); a mask must be grey, it is thresholded at "
                          f"{MASK_THRESHOLD}"]
        mask = np.ascontiguousarray(colour[..., 0])
    return mask, []


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """An RGB image (H, W, 3) as JPEG bytes."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(array: np.ndarray) -> bytes:
    """An RGB image (H, W, 3) or a single-channel mask (H, W) as PNG bytes."""
    import cv2

    pixels = np.ascontiguousarray(array[..., ::-1]) if array.ndim == 3 else np.ascontiguousarray(array)
    ok, buf = cv2.imencode(".png", pixels)
    if not ok:
        raise RuntimeError("PNG encoding failed")  # cv2 fails only on arrays the checks above refuse
    return buf.tobytes()


__all__ = ["MASK_THRESHOLD", "as_binary_mask", "encode_jpeg", "encode_png", "grey_mask_from_file", "read_rgb",
           "read_stored_mask", "rgb_problems", "stored_mask_problems"]
