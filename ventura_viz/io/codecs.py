"""Turning logged image messages into RGB arrays, and RGB arrays into bytes."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ventura_viz.errors import FrameDecodeError


@dataclass(frozen=True)
class EncodedImage:
    """Bytes of one image as stored in the log: `kind` is 'jpeg', 'png' or 'raw'."""

    kind: str
    data: bytes | np.ndarray

RAW_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "8uc1", "8uc3", "16uc1")
JPEG_MAGIC = b"\xff\xd8"
PNG_MAGIC = b"\x89PNG"


def compressed_kind(fmt: str, data: bytes) -> str:
    """'jpeg' or 'png' from the magic bytes, else from a CompressedImage `format` string (or a
    file's suffix). The bytes win: logs and folders hold PNGs named .jpg (a real RC-car
    folder does), and calling them JPEG would put PNG bytes in an export's images/*.jpg and
    give Rerun the wrong media type."""
    head = bytes(data[:4])
    if head.startswith(JPEG_MAGIC):
        return "jpeg"
    if head.startswith(PNG_MAGIC):
        return "png"
    f = (fmt or "").lower()
    if "jpeg" in f or "jpg" in f:
        return "jpeg"
    if "png" in f:
        return "png"
    raise ValueError(f"unknown image encoding {fmt!r}")


PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"   # the IEND chunk every PNG ends with
JPEG_END = b"\xff\xd9"


def complete_file(kind: str, data: bytes) -> bool:
    """Whole bytes of a `kind` image: its magic first and its end marker last (JPEG: within
    the last 32 bytes, for cameras that pad). A truncated file fails; libjpeg would still
    "decode" one, in grey."""
    if kind == "jpeg":
        return data.startswith(JPEG_MAGIC) and JPEG_END in data[-32:]
    if kind == "png":
        return data.startswith(PNG_MAGIC) and data.endswith(PNG_END)
    raise ValueError(f"unknown image encoding {kind!r}")


def looks_valid(kind: str, data: bytes) -> bool:
    """Cheap check of magic bytes, so garbage frames are skipped at open time, not mid-scrub."""
    head = bytes(data[:4])
    if kind == "jpeg":
        return head.startswith(JPEG_MAGIC)
    if kind == "png":
        return head.startswith(PNG_MAGIC)
    return True


def raw_to_rgb(encoding: str, height: int, width: int, step: int, data) -> np.ndarray:
    """A sensor_msgs/Image (or foxglove RawImage) payload as RGB uint8."""
    enc = encoding.lower()
    if enc not in RAW_ENCODINGS:
        raise ValueError(f"unknown image encoding {encoding!r}")
    buf = np.frombuffer(bytes(data) if not isinstance(data, np.ndarray) else data.tobytes(),
                        np.uint8)
    if enc in ("mono16", "16uc1"):
        rows = buf[: height * step].reshape(height, step)[:, : width * 2]
        img16 = rows.copy().view("<u2").reshape(height, width)
        img8 = (img16 >> 8).astype(np.uint8)
        return np.repeat(img8[:, :, None], 3, axis=2)
    channels = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "mono8": 1,
                "8uc1": 1}[enc]
    rows = buf[: height * step].reshape(height, step)[:, : width * channels]
    img = rows.reshape(height, width, channels)
    if enc in ("mono8", "8uc1"):
        return np.repeat(img, 3, axis=2)
    if enc in ("bgr8", "8uc3"):
        return img[:, :, ::-1].copy()
    if enc == "rgba8":
        return img[:, :, :3].copy()
    if enc == "bgra8":
        return img[:, :, 2::-1].copy()
    return img.copy()


def decode_encoded(enc: EncodedImage) -> np.ndarray:
    """RGB uint8 from an EncodedImage; raises FrameDecodeError on bytes that are not an image."""
    if enc.kind == "raw":
        return np.asarray(enc.data)
    arr = np.frombuffer(enc.data, np.uint8) if not isinstance(enc.data, np.ndarray) else enc.data
    img = cv2.imdecode(arr, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FrameDecodeError(f"{enc.kind} bytes do not decode to an image")
    if img.ndim == 2:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_mono(enc: EncodedImage) -> np.ndarray:
    """A single-channel mask (uint8, H x W) from PNG/JPEG bytes."""
    arr = np.frombuffer(enc.data, np.uint8)
    img = cv2.imdecode(arr, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FrameDecodeError(f"{enc.kind} mask bytes do not decode")
    return img


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(img: np.ndarray) -> bytes:
    """PNG of a mono (H x W) or RGB image."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()
