"""Which uploaded bytes count as an image: real PNG, JPEG or WebP, within the size limit.

Magic bytes reject most junk for free; Pillow then parses the header so a file that only starts
like a PNG is refused too. Nothing is decoded in full: captioning backends do that.
"""

from __future__ import annotations

import base64
import binascii
import io

from services.errors import InvalidInput, PayloadTooLarge, UnsupportedMedia

IMAGE_FORMATS = {"PNG": "image/png", "JPEG": "image/jpeg", "WEBP": "image/webp"}


def sniff_format(data: bytes) -> str | None:
    """``PNG`` / ``JPEG`` / ``WEBP`` from the magic bytes, else ``None``."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "PNG"
    if data.startswith(b"\xff\xd8\xff"):
        return "JPEG"
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WEBP"
    return None


def check_image(data: bytes, *, max_bytes: int, field: str = "image") -> str:
    """Validate one upload; returns its MIME type or raises 413 / 415 naming ``field``."""
    if len(data) > max_bytes:
        raise PayloadTooLarge(
            f"{field} is {len(data)} bytes, over the limit of {max_bytes} bytes",
            details={"field": field, "size": len(data), "max_bytes": max_bytes},
        )
    if not data:
        raise InvalidInput(f"{field} is empty", details={"field": field})
    fmt = sniff_format(data)
    if fmt is None:
        raise UnsupportedMedia(
            f"{field} is not a PNG, JPEG or WebP image", details={"field": field}
        )
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format != fmt:
                raise UnsupportedMedia(
                    f"{field} claims {fmt} but parses as {img.format}", details={"field": field}
                )
            img.verify()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise UnsupportedMedia(
            f"{field} is not a valid {fmt} image: {exc}", details={"field": field}
        ) from exc
    return IMAGE_FORMATS[fmt]


def decode_base64_image(text: str, *, max_bytes: int, field: str) -> bytes:
    """Decode a base64 image, refusing oversize input before decoding it."""
    if len(text) > (max_bytes * 4) // 3 + 8:
        raise PayloadTooLarge(
            f"{field} is over the limit of {max_bytes} bytes",
            details={"field": field, "max_bytes": max_bytes},
        )
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidInput(f"{field} is not valid base64", details={"field": field}) from exc
    check_image(data, max_bytes=max_bytes, field=field)
    return data
