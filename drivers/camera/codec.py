"""Pixel formats of monochrome GenICam cameras: raw buffer bytes ⇄ uint16 images.

The camera's "wire format" is its pixel format (PFNC names). This module is
pure numpy and does no I/O, so every layout is tested with literal bytes.
Decoding is ours rather than harvesters' so that the packed layouts, line
padding and the copy out of the driver's buffer are under our control and
tested; every result is a new array that owns its memory.

Layouts (pixels in row-major order, ``p0`` first):

- ``Mono8``: one byte per pixel. ``Mono10/12/14/16``: little-endian uint16,
  value in the low bits.
- ``Mono10Packed`` / ``Mono12Packed`` (GigE Vision "group packed", 2 pixels in
  3 bytes): ``b0 = p0 >> (n-8)``, ``b2 = p1 >> (n-8)``, and ``b1`` holds the
  low ``n-8`` bits of ``p0`` in its low nibble and of ``p1`` in its high nibble.
- ``Mono10p`` / ``Mono12p`` (PFNC LSB-first bit packing): the pixels form one
  little-endian bit stream; ``Mono12p`` is 2 pixels in 3 bytes
  (``p0 = b0 | (b1 & 0xF) << 8``, ``p1 = b1 >> 4 | b2 << 4``), ``Mono10p`` 4
  pixels in 5 bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "PIXEL_FORMATS",
    "PixelFormat",
    "decode_frame",
    "encode_frame",
    "frame_bytes",
]


@dataclass(frozen=True)
class PixelFormat:
    """A monochrome PFNC pixel format: significant bits and byte layout."""

    name: str
    bits: int
    layout: str  # "u8", "u16", "group" (GigE xxPacked), "lsb" (PFNC xxp)

    @property
    def packed(self) -> bool:
        return self.layout in ("group", "lsb")


PIXEL_FORMATS: dict[str, PixelFormat] = {
    f.name: f
    for f in (
        PixelFormat("Mono8", 8, "u8"),
        PixelFormat("Mono10", 10, "u16"),
        PixelFormat("Mono12", 12, "u16"),
        PixelFormat("Mono14", 14, "u16"),
        PixelFormat("Mono16", 16, "u16"),
        PixelFormat("Mono10Packed", 10, "group"),
        PixelFormat("Mono12Packed", 12, "group"),
        PixelFormat("Mono10p", 10, "lsb"),
        PixelFormat("Mono12p", 12, "lsb"),
    )
}

# (bytes, pixels) per packing group
_GROUP = {("group", 10): (3, 2), ("group", 12): (3, 2), ("lsb", 10): (5, 4), ("lsb", 12): (3, 2)}


def _format(name: str) -> PixelFormat:
    try:
        return PIXEL_FORMATS[name]
    except KeyError:
        raise ValueError(
            f"pixel format {name!r} is not a supported monochrome format; "
            f"supported: {sorted(PIXEL_FORMATS)}"
        ) from None


def frame_bytes(pixel_format: str, n_pixels: int) -> int:
    """Bytes that ``n_pixels`` occupy in ``pixel_format`` (a trailing partial group rounds up)."""
    fmt = _format(pixel_format)
    if fmt.layout == "u8":
        return n_pixels
    if fmt.layout == "u16":
        return 2 * n_pixels
    nbytes, npix = _GROUP[(fmt.layout, fmt.bits)]
    return (n_pixels * fmt.bits + 7) // 8 if fmt.layout == "lsb" else -(-n_pixels // npix) * nbytes


def _unpack(fmt: PixelFormat, b: np.ndarray, n: int) -> np.ndarray:
    """Unpack ``n`` pixels from uint8 ``b`` (already at least frame_bytes long)."""
    nbytes, npix = _GROUP[(fmt.layout, fmt.bits)]
    groups = -(-n // npix)
    need = groups * nbytes
    if b.size < need:  # trailing partial group: pad with zeros
        b = np.concatenate((b, np.zeros(need - b.size, dtype=np.uint8)))
    g = b[:need].reshape(groups, nbytes).astype(np.uint16)
    if fmt.layout == "group":
        low = fmt.bits - 8
        mask = (1 << low) - 1
        p0 = (g[:, 0] << low) | (g[:, 1] & mask)
        p1 = (g[:, 2] << low) | ((g[:, 1] >> 4) & mask)
        out = np.stack((p0, p1), axis=1)
    elif fmt.bits == 12:
        p0 = g[:, 0] | ((g[:, 1] & 0x0F) << 8)
        p1 = (g[:, 1] >> 4) | (g[:, 2] << 4)
        out = np.stack((p0, p1), axis=1)
    else:  # Mono10p
        p0 = g[:, 0] | ((g[:, 1] & 0x03) << 8)
        p1 = (g[:, 1] >> 2) | ((g[:, 2] & 0x0F) << 6)
        p2 = (g[:, 2] >> 4) | ((g[:, 3] & 0x3F) << 4)
        p3 = (g[:, 3] >> 6) | (g[:, 4] << 2)
        out = np.stack((p0, p1, p2, p3), axis=1)
    return out.reshape(-1)[:n]


def decode_frame(
    raw: bytes | bytearray | memoryview | np.ndarray,
    pixel_format: str,
    width: int,
    height: int,
    *,
    offset: int = 0,
    line_pitch: int | None = None,
) -> np.ndarray:
    """Decode a raw buffer into an image.

    Parameters
    ----------
    raw : bytes-like or ndarray of uint8
        The driver's buffer (may be longer than the image).
    pixel_format : str
        PFNC name, one of :data:`PIXEL_FORMATS`.
    width, height : int
        Image size in pixels.
    offset : int
        Byte offset of the image in ``raw``.
    line_pitch : int, optional
        Bytes from one line to the next when lines carry padding (GenTL
        ``x_padding``); by default lines are contiguous.

    Returns
    -------
    ndarray of uint16, shape (height, width)
        A new array, independent of ``raw``.
    """
    fmt = _format(pixel_format)
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise ValueError(f"image size must be at least 1x1, got {width}x{height}")
    b = np.frombuffer(raw, dtype=np.uint8) if not isinstance(raw, np.ndarray) else raw
    if b.dtype != np.uint8 or b.ndim != 1:
        raise ValueError(f"raw buffer must be 1-D uint8, got {b.dtype} {b.shape}")
    b = b[offset:]
    line = frame_bytes(pixel_format, width)
    if line_pitch is not None and line_pitch != line:
        if line_pitch < line:
            raise ValueError(f"line pitch {line_pitch} is shorter than a line of {line} bytes")
        if b.size < line_pitch * (height - 1) + line:
            raise ValueError(
                f"buffer of {b.size} bytes is too short for {height} lines of pitch {line_pitch}"
            )
        rows = np.lib.stride_tricks.as_strided(
            b, shape=(height, line), strides=(line_pitch, 1), writeable=False
        )
        return np.stack([decode_frame(r, pixel_format, width, 1)[0] for r in rows])
    need = frame_bytes(pixel_format, width * height)
    if b.size < need:
        raise ValueError(
            f"buffer of {b.size} bytes is too short for a {width}x{height} {pixel_format} "
            f"image ({need} bytes)"
        )
    n = width * height
    if fmt.layout == "u8":
        out = b[:n].astype(np.uint16)
    elif fmt.layout == "u16":
        out = b[: 2 * n].view("<u2").astype(np.uint16)
        # Bits above the format's depth are undefined padding on some cameras.
        if fmt.bits < 16:
            out &= np.uint16((1 << fmt.bits) - 1)
    else:
        out = _unpack(fmt, b[:need], n)
    return out.reshape(height, width)


def encode_frame(image: np.ndarray, pixel_format: str) -> bytes:
    """Pack a uint16 (H, W) image into ``pixel_format`` bytes (the inverse of decode_frame).

    Used by simulators and tests; values must fit the format's bit depth.
    """
    fmt = _format(pixel_format)
    img = np.asarray(image)
    if img.ndim != 2 or not np.issubdtype(img.dtype, np.integer):
        raise ValueError(f"image must be an integer (H, W) array, got {img.dtype} {img.shape}")
    flat = img.ravel().astype(np.uint32)
    if flat.size and int(flat.max()) >= 1 << fmt.bits:
        raise ValueError(f"pixel value {int(flat.max())} does not fit {fmt.bits}-bit {fmt.name}")
    if fmt.layout == "u8":
        return flat.astype(np.uint8).tobytes()
    if fmt.layout == "u16":
        return flat.astype("<u2").tobytes()
    _, npix = _GROUP[(fmt.layout, fmt.bits)]
    n = flat.size
    groups = -(-n // npix)
    padded = np.zeros(groups * npix, dtype=np.uint32)
    padded[:n] = flat
    p = padded.reshape(groups, npix)
    if fmt.layout == "group":
        low = fmt.bits - 8
        mask = (1 << low) - 1
        g = np.stack(
            (p[:, 0] >> low, (p[:, 0] & mask) | ((p[:, 1] & mask) << 4), p[:, 1] >> low), axis=1
        )
    elif fmt.bits == 12:
        g = np.stack(
            (p[:, 0] & 0xFF, (p[:, 0] >> 8) | ((p[:, 1] & 0x0F) << 4), p[:, 1] >> 4), axis=1
        )
    else:
        word = p[:, 0].astype(np.uint64) | (p[:, 1].astype(np.uint64) << 10)
        word |= (p[:, 2].astype(np.uint64) << 20) | (p[:, 3].astype(np.uint64) << 30)
        g = np.stack([(word >> (8 * k)) & 0xFF for k in range(5)], axis=1)
    out = g.astype(np.uint8).reshape(-1)
    return out[: frame_bytes(pixel_format, n)].tobytes()
