"""Image files: size from the header (checked against MAX_IMAGE_PIXELS before decoding),
decoding to RGB, and a completeness check for check-data.

PNG and JPEG headers are read here (JPEG: the frame header, and the EXIF orientation that
OpenCV applies, so the size is the decoded one); other formats through Pillow. Decoding is
OpenCV's. Every failure is a DataFormatError naming the file.
"""

from __future__ import annotations

import io
import struct
import warnings
from pathlib import Path

import cv2
import numpy as np

from .errors import DataFormatError
from .files import open_checked, read_bytes
from .limits import MAX_IMAGE_BYTES, MAX_IMAGE_PIXELS

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"
_JPEG_EOI, _JPEG_SOS, _JPEG_APP1 = 0xD9, 0xDA, 0xE1
_JPEG_STANDALONE = {0x01, *range(0xD0, 0xD9)}  # markers without a length field
_JPEG_SOF = {*range(0xC0, 0xD0)} - {0xC4, 0xC8, 0xCC}  # frame headers (not DHT, JPG, DAC)
_EXIF_ORIENTATION = 0x0112
_TRANSPOSED = (5, 6, 7, 8)  # EXIF orientations that swap width and height
HEADER_BYTES = 1 << 16  # image_size reads this much first (enough unless EXIF/ICC is large)


def _png_size(data: bytes) -> tuple[int, int] | None:
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", data[16:24])


def _exif_orientation(segment: bytes) -> int:
    """EXIF orientation tag of an APP1 segment's payload (1 when absent or unreadable)."""
    if not segment.startswith(b"Exif\0\0"):
        return 1
    tiff = segment[6:]
    order = {b"II": "<", b"MM": ">"}.get(tiff[:2])
    if order is None or len(tiff) < 8:
        return 1
    (ifd,) = struct.unpack(order + "I", tiff[4:8])
    if ifd + 2 > len(tiff):
        return 1
    (count,) = struct.unpack(order + "H", tiff[ifd : ifd + 2])
    for k in range(count):
        entry = tiff[ifd + 2 + 12 * k : ifd + 14 + 12 * k]
        if len(entry) < 12:
            return 1
        tag, kind = struct.unpack(order + "HH", entry[:4])
        if tag == _EXIF_ORIENTATION and kind == 3:  # SHORT
            return struct.unpack(order + "H", entry[8:10])[0]
    return 1


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) as decoded (EXIF orientation applied), None if no frame header."""
    pos, orientation = 2, 1
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_STANDALONE:
            pos += 2
            continue
        if marker in (_JPEG_EOI, _JPEG_SOS):
            return None
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        segment = data[pos + 4 : pos + 2 + length]
        if marker == _JPEG_APP1:
            orientation = _exif_orientation(segment)
        elif marker in _JPEG_SOF:
            if len(segment) < 5:
                return None
            height, width = struct.unpack(">HH", segment[1:5])
            return (height, width) if orientation in _TRANSPOSED else (width, height)
        pos += 2 + length
    return None


def _pillow_size(data: bytes, path: Path) -> tuple[int, int] | None:
    from PIL import Image, UnidentifiedImageError

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            with Image.open(io.BytesIO(data)) as image:
                return image.size
        except UnidentifiedImageError:
            return None
        except Image.DecompressionBombError:
            msg = (f"image header declares more than {2 * Image.MAX_IMAGE_PIXELS} pixels, "
                   "Pillow's limit for formats other than PNG and JPEG")  # fmt: skip
            raise DataFormatError(path, None, msg) from None
        except (OSError, ValueError, SyntaxError, struct.error) as error:
            raise DataFormatError(path, None, f"unreadable image header: {error}") from None


def header_size(data: bytes, path: str | Path, max_pixels: int | None = None) -> tuple[int, int]:
    """(width, height) of encoded image ``data`` from its header, within MAX_IMAGE_PIXELS."""
    path = Path(path)
    if data.startswith(PNG_SIGNATURE):
        size = _png_size(data)
    elif data.startswith(JPEG_SOI):
        size = _jpeg_size(data)
    else:
        size = _pillow_size(data, path)
    if size is None:
        msg = "image could not be decoded: not a known format, or its header is broken"
        raise DataFormatError(path, None, msg)
    width, height = size
    if width < 1 or height < 1:
        raise DataFormatError(
            path, None, f"image header declares an empty {width} x {height} image"
        )
    allowed = MAX_IMAGE_PIXELS.value(max_pixels)
    if width * height > allowed:
        msg = (
            f"image header declares {width} x {height} = {width * height} pixels, more than the "
            f"{allowed} allowed (set {MAX_IMAGE_PIXELS.env} to raise the limit)"
        )
        raise DataFormatError(path, None, msg)
    return width, height


def image_size(path: str | Path, max_pixels: int | None = None) -> tuple[int, int]:
    """(width, height) of the image file at ``path`` from its header (nothing is decoded;
    the file is read only as far as the header when that lies in its first HEADER_BYTES)."""
    with open_checked(path, MAX_IMAGE_BYTES, "image file") as handle:
        data = handle.read(HEADER_BYTES)
        try:
            return header_size(data, path, max_pixels)
        except DataFormatError:
            if len(data) < HEADER_BYTES:
                raise
            data += handle.read(MAX_IMAGE_BYTES.value())  # the header is longer: read it all
    return header_size(data, path, max_pixels)


def _complete(data: bytes) -> bool:
    """Whether a PNG reaches its IEND chunk / a JPEG has an end marker after its first scan
    (entropy-coded data never contains 0xFFD9, so a truncated JPEG has none). Other formats:
    True."""
    if data.startswith(PNG_SIGNATURE):
        pos = len(PNG_SIGNATURE)
        while pos + 8 <= len(data):
            (length,) = struct.unpack(">I", data[pos : pos + 4])
            if data[pos + 4 : pos + 8] == b"IEND":
                return True
            pos += 12 + length
        return False
    if data.startswith(JPEG_SOI):
        scan = data.find(b"\xff\xda")
        return scan >= 0 and data.rfind(b"\xff\xd9") > scan
    return True


def read_image(
    path: str | Path, *, max_pixels: int | None = None, verify: bool = False
) -> np.ndarray:
    """Decode an image file to (H, W, 3) uint8 RGB; DataFormatError naming the path on failure.

    The header is checked against MAX_IMAGE_PIXELS (or ``max_pixels``) before decoding;
    ``verify`` also refuses truncated PNG / JPEG files (which OpenCV decodes with grey rows).
    """
    path = Path(path)
    data = read_bytes(path, MAX_IMAGE_BYTES, "image file")
    header_size(data, path, max_pixels)
    if verify and not _complete(data):
        raise DataFormatError(path, None, "image file is truncated")
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as error:
        raise DataFormatError(path, None, f"image could not be decoded: {error.msg}") from None
    if image is None:
        raise DataFormatError(path, None, "image could not be decoded")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
