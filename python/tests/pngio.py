"""A small PNG reader and writer (gray or RGB, 8 or 16 bits, not interlaced), so that the
tests decode files independently of the library under test, with numpy and zlib only."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3}  # PNG colour type -> samples per pixel


def read_png(path: Path) -> np.ndarray:
    """The samples of a PNG file: (H, W) for gray, (H, W, 3) for RGB; uint8 or uint16."""
    data = Path(path).read_bytes()
    assert data[:8] == _SIGNATURE, f"{path} is not a PNG"
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    assert header is not None, f"{path} has no header"
    width, height, depth, colour, _, _, interlace = header
    assert colour in _CHANNELS and depth in (8, 16) and interlace == 0, header
    channels = _CHANNELS[colour]
    bpp = channels * depth // 8
    stride = width * bpp
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8)
    raw = raw.reshape(height, stride + 1)
    out = np.zeros((height, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        out[y] = _unfilter(int(raw[y, 0]), raw[y, 1:].astype(np.int32), prev, bpp)
        prev = out[y].astype(np.int32)
    if depth == 16:
        samples = out.view(">u2").astype(np.uint16)
    else:
        samples = out
    shape = (height, width) if channels == 1 else (height, width, channels)
    return samples.reshape(shape)


def _unfilter(kind: int, line: np.ndarray, prev: np.ndarray, bpp: int) -> np.ndarray:
    if kind == 0:
        return line.astype(np.uint8)
    if kind == 2:
        return ((line + prev) & 0xFF).astype(np.uint8)
    cur = line.copy()
    for x in range(len(cur)):
        left = int(cur[x - bpp]) if x >= bpp else 0
        up = int(prev[x])
        if kind == 1:
            pred = left
        elif kind == 3:
            pred = (left + up) >> 1
        elif kind == 4:
            up_left = int(prev[x - bpp]) if x >= bpp else 0
            p = left + up - up_left
            pa, pb, pc = abs(p - left), abs(p - up), abs(p - up_left)
            pred = left if pa <= pb and pa <= pc else (up if pb <= pc else up_left)
        else:
            raise ValueError(f"unknown PNG filter {kind}")
        cur[x] = (int(cur[x]) + pred) & 0xFF
    return cur.astype(np.uint8)


def write_png(path: Path, samples: np.ndarray) -> None:
    """Writes uint8 or uint16 samples, (H, W) or (H, W, 3), as a PNG without filtering."""
    assert samples.dtype in (np.uint8, np.uint16), samples.dtype
    height, width = samples.shape[:2]
    colour = 0 if samples.ndim == 2 else 2
    depth = 8 * samples.dtype.itemsize
    rows = samples.astype(samples.dtype.newbyteorder(">")).reshape(height, -1).view(np.uint8)
    raw = np.hstack([np.zeros((height, 1), dtype=np.uint8), rows]).tobytes()

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    Path(path).write_bytes(
        _SIGNATURE
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )
