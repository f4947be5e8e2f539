"""Checks that a publisher's files are what they claim, for ``prepare`` and the text readers.

Text files (lists, calibration, intrinsics, poses) are read as UTF-8; bytes that are not text
are an error naming the file and what it should hold. ``check_samples`` looks at every file a
manifest is about to index, cheaply: a PNG must start with a PNG header of the right kind
(a depth map is single-channel 16-bit) and end with the PNG end chunk, an image must start
like a PNG or a JPEG, a text file of numbers must parse to the right count. A file that fails
the cheap look is decoded in full before it is called bad, so an unusual but readable file
passes.
"""

from __future__ import annotations

import io
import os
import struct
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from .manifest import DatasetError

__all__ = ["read_text", "read_numbers", "image_problem", "depth_problem", "mask_problem",
           "numbers_problem", "check_samples"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
JPEG_SIGNATURE = b"\xff\xd8\xff"
_COLOUR_TYPES = {0: "grey", 2: "colour", 3: "palette", 4: "grey + alpha", 6: "colour + alpha"}

DEPTH = "a single-channel 16-bit PNG"
MASK = "a single-channel PNG"


def _text_problem(data: bytes) -> str | None:
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        return f"not text (byte 0x{data[exc.start]:02x} at offset {exc.start} is not UTF-8)"
    if "\x00" in text:
        return f"not text (a NUL byte at offset {text.index(chr(0))})"
    return None


def read_text(path: Path, what: str, expected: str) -> str:
    """The text of ``path``; bytes that are not UTF-8 text are a one-line error naming the file,
    ``what`` it is and what it should hold (``expected``)."""
    data = Path(path).read_bytes()
    problem = _text_problem(data)
    if problem:
        raise DatasetError(f"{what} {path}: {problem}; expected {expected}")
    return data.decode("utf-8-sig")


def _numbers(data: bytes) -> np.ndarray | str:
    """The numbers of whitespace-separated text, as ``np.loadtxt`` reads them (float64, at
    least 1-d), or why ``data`` is not such text."""
    problem = _text_problem(data)
    if problem:
        return problem
    try:
        return np.loadtxt(io.StringIO(data.decode("utf-8-sig")), dtype=np.float64, ndmin=1)
    except ValueError as exc:
        return f"not numbers ({exc})"


def read_numbers(path: Path, what: str, expected: str) -> np.ndarray:
    """The numbers of a text file; a file that is not numbers is an error naming it."""
    values = _numbers(Path(path).read_bytes())
    if isinstance(values, str):
        raise DatasetError(f"{what} {path}: {values}; expected {expected}")
    return values


def numbers_problem(path: Path, counts: tuple[int, ...], what: str, expected: str) -> str | None:
    """Why ``path`` is not a text file of one of ``counts`` numbers (``what`` they are, e.g.
    ``"intrinsics"``), or ``None``."""
    values = _numbers(Path(path).read_bytes())
    if isinstance(values, str):
        return f"{values}; expected {expected}"
    if values.size not in counts:
        return f"{what} hold {values.size} numbers; expected {expected}"
    return None


def _png_header(path: Path) -> tuple[int, int] | None:
    """``(bit depth, colour type)`` of a file that starts with a PNG header and ends with the
    PNG end chunk, else ``None``."""
    with open(path, "rb") as fh:
        head = fh.read(33)
        if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
            return None
        fh.seek(-len(PNG_END), os.SEEK_END)
        if fh.read() != PNG_END:
            return None
    bits, colour = struct.unpack(">BB", head[24:26])
    return bits, colour


def _starts_with(path: Path, signature: bytes) -> bool:
    with open(path, "rb") as fh:
        return fh.read(len(signature)) == signature


def image_problem(path: Path) -> str | None:
    """Why ``path`` is not an image, or ``None``."""
    if _png_header(path) is not None or _starts_with(path, JPEG_SIGNATURE):
        return None
    if cv2.imread(str(path), cv2.IMREAD_COLOR) is None:
        return "cannot be decoded as an image; expected a PNG or JPEG image"
    return None


def _single_channel_problem(path: Path, expected: str, bits_ok: tuple[int, ...]) -> str | None:
    header = _png_header(path)
    if header is not None:
        bits, colour = header
        if colour == 0 and bits in bits_ok:
            return None
        article = "an" if bits == 8 else "a"
        return (f"expected {expected}, got {article} {bits}-bit "
                f"{_COLOUR_TYPES.get(colour, 'unknown')} PNG")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return f"cannot be decoded as an image; expected {expected}"
    channels = 1 if raw.ndim == 2 else raw.shape[2]
    if channels != 1 or (bits_ok == (16,) and raw.dtype != np.uint16):
        return f"expected {expected}, got {raw.dtype} with {channels} channel(s)"
    return None


def depth_problem(path: Path) -> str | None:
    """Why ``path`` is not a depth map (single-channel 16-bit), or ``None``."""
    return _single_channel_problem(path, DEPTH, (16,))


def mask_problem(path: Path) -> str | None:
    """Why ``path`` is not a mask (single-channel, any bit depth), or ``None``."""
    return _single_channel_problem(path, MASK, (1, 2, 4, 8, 16))


#: sample field -> check, for the fields every publisher layout shares
FIELD_CHECKS: dict[str, Callable[[Path], str | None]] = {
    "image": image_problem, "prev": image_problem, "next": image_problem,
    "sparse_depth": depth_problem, "ground_truth": depth_problem, "validity_map": mask_problem,
}


def check_samples(prep: Any, splits: dict[str, list[dict]], resolve: Callable[[str], Path],
                  checks: dict[str, Callable[[Path], str | None]] | None = None) -> None:
    """Check every file the samples of ``splits`` name, once each, in sorted order of names.

    ``checks`` adds or replaces field checks (``FIELD_CHECKS``); a field without a check is not
    looked at. A bad file goes to ``prep.bad``: an error naming it (the first in sorted order),
    or under ``on_bad_sample: skip`` a recorded skip, and the samples naming it are left out.
    """
    table = {**FIELD_CHECKS, **(checks or {})}
    fields: dict[str, Callable[[Path], str | None]] = {}
    for samples in splits.values():
        for sample in samples:
            for key, value in sample.items():
                if key in table and isinstance(value, str):
                    fields.setdefault(value, table[key])
    bad = set()
    for name in sorted(fields):
        path = resolve(name)
        try:
            problem = fields[name](path)
        except OSError as exc:
            problem = f"cannot be read ({exc.strerror or exc})"
        if problem:
            prep.bad(path, problem)
            bad.add(name)
    if bad:
        for split, samples in splits.items():
            splits[split] = [s for s in samples
                             if not bad & {v for v in s.values() if isinstance(v, str)}]
