"""KITTI ``ImageSets`` split files: one frame id per line (``000123``).

Frame ids are kept as zero-padded strings because they name files
(``label_2/000123.txt``); an id written unpadded (``123``) is padded to six
digits so that both spellings name the same frame.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, List

from .errors import KittiFormatError, PathLike, read_text_file

FRAME_ID_DIGITS = 6


def read_split(path: PathLike) -> List[str]:
    """Frame ids in file order; blank lines skipped; a non-numeric id is an error."""
    path = Path(path)
    text = read_text_file(path, "split")
    ids: List[str] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        item = line.strip()
        if not item:
            continue
        if not item.isdigit() or not item.isascii():
            raise KittiFormatError(path, f"expected a numeric frame id, got {item!r}", lineno)
        ids.append(item.zfill(FRAME_ID_DIGITS))
    return ids


def write_split(path: PathLike, frame_ids: Iterable[str]) -> None:
    """Write one id per line (ids are validated and padded like :func:`read_split` reads them)."""
    out: List[str] = []
    for item in frame_ids:
        item = str(item).strip()
        if not item.isdigit():
            raise ValueError(f"frame id must be numeric, got {item!r}")
        out.append(item.zfill(FRAME_ID_DIGITS))
    Path(path).write_text("".join(i + "\n" for i in out))
