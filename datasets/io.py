"""File formats: PFM, images and masks, KITTI 16-bit disparity PNG, and disparity export.

Every reader turns a missing, corrupt or truncated file into a :class:`DatasetError` that
names the file; writers write a temporary file beside the target and rename it, so that an
interrupted run never leaves half a file.
"""

from __future__ import annotations

import io
import os
import re
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from dicc.datasets.errors import DatasetError
from dicc.files import atomic_write

PathLike = str | os.PathLike

# The largest frame any reader decodes: images and RDS frames alike. A header can claim any
# size; beyond these bounds decoding would take gigabytes (one float32 RGB view of 64 Mpx is
# already 768 MiB), so the file is refused before its pixels are read.
MAX_SIDE = 16384
MAX_PIXELS = 2**26
SIZE_LIMIT = f"at most {MAX_SIDE} px a side and {MAX_PIXELS // 2**20} Mpx are read"

# Pillow's errors for unreadable images are spread over several exception types.
_IMAGE_ERRORS = (OSError, SyntaxError, ValueError)


def check_size(what: str, height: int, width: int, fix: str) -> None:
    """Refuse an empty frame, or one beyond :data:`MAX_SIDE` / :data:`MAX_PIXELS`.

    ``what`` names the file (and part of it), ``fix`` says what to do, e.g. "downscale it".
    """
    if not (1 <= height <= MAX_SIDE and 1 <= width <= MAX_SIDE and height * width <= MAX_PIXELS):
        raise DatasetError(f"{what} is {height}x{width} px (height x width); {SIZE_LIMIT}; {fix}")


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder."""
    atomic_write(path, lambda handle: handle.write(data), error=DatasetError)


def _read_bytes(path: PathLike, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"missing {what} {path}") from None
    except OSError as err:
        raise DatasetError(f"cannot read {what} {path}: {err.strerror}") from err


# --- PFM -------------------------------------------------------------------------------------

_PFM_INT = re.compile(rb"[0-9]{1,9}")


def decode_pfm(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """Decode PFM bytes to float32 (H, W) (``Pf``) or (H, W, 3) (``PF``), rows top to bottom.

    Both endiannesses (negative scale = little endian); inf and NaN are kept as stored.
    """
    tokens: list[bytes] = []
    pos = 0
    # Header: magic, width, height, scale, separated by whitespace; exactly one whitespace
    # byte follows the scale and then the raster starts.
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace() and pos - start < 64:
            pos += 1
        if pos == start or pos >= len(data):
            raise DatasetError(f"{name}: truncated or malformed PFM header; rewrite the file")
        tokens.append(data[start:pos])
    pos += 1
    magic, width_token, height_token, scale_token = tokens
    if magic not in (b"PF", b"Pf"):
        raise DatasetError(f"{name}: not a PFM file (magic {magic[:8]!r}, expected PF or Pf)")
    if not (_PFM_INT.fullmatch(width_token) and _PFM_INT.fullmatch(height_token)):
        raise DatasetError(
            f"{name}: PFM size {width_token[:16]!r} x {height_token[:16]!r} is not two integers"
        )
    width, height = int(width_token), int(height_token)
    try:
        scale = float(scale_token.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        scale = 0.0
    if width == 0 or height == 0 or not np.isfinite(scale) or scale == 0:
        raise DatasetError(
            f"{name}: malformed PFM header (size {width}x{height}, scale {scale_token[:16]!r})"
        )
    channels = 3 if magic == b"PF" else 1
    count = width * height * channels
    if len(data) - pos < 4 * count:
        raise DatasetError(
            f"{name}: truncated PFM ({len(data) - pos} data bytes, expected {4 * count} for "
            f"{width}x{height}x{channels}); the file is incomplete"
        )
    dtype = "<f4" if scale < 0 else ">f4"
    raster = np.frombuffer(data, dtype=dtype, count=count, offset=pos).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(raster.reshape(shape)[::-1])


def encode_pfm(array: np.ndarray, little_endian: bool = True) -> bytes:
    """Encode float (H, W) or (H, W, 3) as PFM bytes (rows stored bottom to top)."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 2:
        magic = "Pf"
    elif array.ndim == 3 and array.shape[2] == 3:
        magic = "PF"
    else:
        raise ValueError(f"PFM holds (H, W) or (H, W, 3) arrays, got shape {array.shape}")
    height, width = array.shape[:2]
    scale = -1.0 if little_endian else 1.0
    header = f"{magic}\n{width} {height}\n{scale}\n".encode("ascii")
    raster = np.ascontiguousarray(array[::-1], dtype="<f4" if little_endian else ">f4")
    return header + raster.tobytes()


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file: float32 (H, W) or (H, W, 3), top row first, inf preserved."""
    return decode_pfm(_read_bytes(path, "PFM file"), str(path))


def write_pfm(path: PathLike, array: np.ndarray, little_endian: bool = True) -> None:
    """Write float (H, W) or (H, W, 3) to a PFM file, atomically."""
    atomic_write_bytes(path, encode_pfm(array, little_endian))


def read_disparity_pfm(path: PathLike) -> np.ndarray:
    """Disparity from a PFM (SceneFlow, Middlebury, ETH3D): float32 (H, W), inf = unknown."""
    array = read_pfm(path)
    # Some writers store disparity in the first channel of a colour PFM.
    return array[..., 0].copy() if array.ndim == 3 else array


# --- images ----------------------------------------------------------------------------------


_DOWNSCALE = "downscale the image"


def _open_image(path: PathLike, what: str) -> Image.Image:
    """Open and decode ``path``, refusing a size beyond :func:`check_size` from its header."""
    if not Path(path).is_file():
        raise DatasetError(f"missing {what} {path}")
    try:
        with warnings.catch_warnings():
            # Pillow warns from 89 Mpx; such images are refused below with one line instead.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(path)  # reads the header only
        check_size(f"{path}: the {what}", image.height, image.width, _DOWNSCALE)
        image.load()
    except DatasetError:  # refused by its size (a ValueError, so caught before those below)
        image.close()
        raise
    except Image.DecompressionBombError:
        raise DatasetError(
            f"{path}: the {what} is larger than Pillow decodes safely; {SIZE_LIMIT}; {_DOWNSCALE}"
        ) from None
    except _IMAGE_ERRORS as err:
        raise DatasetError(
            f"{path}: corrupt or truncated {what} ({err}); replace the file"
        ) from None
    return image


def read_image(path: PathLike) -> np.ndarray:
    """Read an 8- or 16-bit image as float32 (H, W, 3) in [0, 1]; grayscale is replicated."""
    image = _open_image(path, "image")
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        gray = np.asarray(image, dtype=np.float32) / 65535.0
        return np.repeat(np.clip(gray, 0, 1)[..., None], 3, axis=2)
    if image.mode == "F":
        gray = np.asarray(image, dtype=np.float32)
        return np.repeat(np.clip(gray, 0, 1)[..., None], 3, axis=2)
    return np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0


def read_mask(path: PathLike) -> np.ndarray:
    """Read an 8-bit mask image (mask0nocc.png, obj_map.png) as uint8 (H, W)."""
    image = _open_image(path, "mask image")
    if image.mode in ("1", "RGB", "RGBA", "P", "LA"):
        image = image.convert("L")
    array = np.asarray(image)
    if array.ndim != 2:
        raise DatasetError(f"{path}: expected a single-channel mask image, got mode {image.mode}")
    return np.clip(array, 0, 255).astype(np.uint8)


def write_image(path: PathLike, image: np.ndarray) -> None:
    """Write float (H, W, 3) or (H, W) in [0, 1] (or uint8) as an 8-bit PNG, atomically."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    atomic_write_bytes(path, buffer.getvalue())


# --- KITTI 16-bit disparity PNG --------------------------------------------------------------


def read_kitti_png(path: PathLike) -> np.ndarray:
    """Read a KITTI disparity PNG (uint16, disparity * 256, 0 = unknown).

    Returns float32 (H, W) pixels with inf where the PNG holds 0 (the same unknown marker as
    PFM ground truth).
    """
    image = _open_image(path, "KITTI disparity PNG")
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise DatasetError(
            f"{path}: KITTI disparity must be a 16-bit grayscale PNG, got mode {image.mode}; "
            "is this an image instead of a disp_occ/disp_noc file?"
        )
    raw = np.asarray(image).astype(np.float32)
    return np.where(raw > 0, raw / 256.0, np.inf).astype(np.float32)


def encode_kitti_png(disp: np.ndarray, valid: np.ndarray | None = None) -> bytes:
    """KITTI submission PNG bytes: uint16 round(d * 256), at least 1 where valid, 0 elsewhere.

    ``disp``: (H, W) pixels. ``valid``: (H, W) bool; by default every finite d >= 0.
    """
    disp = np.asarray(disp, dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"a disparity map is (H, W), got shape {disp.shape}")
    finite = np.isfinite(disp) & (disp >= 0)
    valid = finite if valid is None else (np.asarray(valid, bool) & finite)
    scaled = np.round(np.where(valid, disp, 0) * 256.0)
    raw = np.where(valid, np.clip(scaled, 1, 65535), 0).astype(np.uint16)
    buffer = io.BytesIO()
    Image.fromarray(raw).save(buffer, format="PNG")
    return buffer.getvalue()


def write_kitti_png(path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write a KITTI disparity PNG (see :func:`encode_kitti_png`), atomically."""
    atomic_write_bytes(path, encode_kitti_png(disp, valid))


def save_disparity(path: PathLike, disp) -> None:
    """Export an (H, W) disparity map (numpy or torch, pixels) by the file's suffix.

    ``.png``: KITTI 16-bit format; ``.pfm``: float PFM; ``.npy``: float32 numpy array.
    """
    if hasattr(disp, "detach"):
        disp = disp.detach().cpu().numpy()
    disp = np.asarray(disp, dtype=np.float32)
    if disp.ndim != 2:
        raise ValueError(f"a disparity map is (H, W), got shape {disp.shape}")
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        write_kitti_png(path, disp)
    elif suffix == ".pfm":
        write_pfm(path, disp)
    elif suffix == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, disp)
        atomic_write_bytes(path, buffer.getvalue())
    else:
        raise DatasetError(f"{path}: unknown disparity format {suffix!r}; use .png, .pfm or .npy")
