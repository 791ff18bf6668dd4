"""Typed errors for KITTI files.

A bad KITTI file usually turns up deep inside a long evaluation or training run;
the message must let a person open the right file at the right line without a
traceback, so every error carries the path and (when known) the 1-based line.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

PathLike = Union[str, Path]


class KittiFormatError(ValueError):
    """A KITTI file (label, calib, split) exists but its content is malformed.

    ``str(err)`` is one line: ``"<path>:<line>: <what is wrong>"`` (``"<path>: ..."``
    when the problem is not tied to a line).
    """

    def __init__(self, path: Optional[PathLike], problem: str, lineno: Optional[int] = None):
        self.path = None if path is None else str(path)
        self.lineno = lineno
        self.problem = problem
        where = self.path if self.path is not None else "<input>"
        if lineno is not None:
            where = f"{where}:{lineno}"
        super().__init__(f"{where}: {problem}")


class KittiFileNotFoundError(KittiFormatError, FileNotFoundError):
    """A KITTI file that the caller asked for does not exist.

    It is both a :class:`KittiFormatError` (so one ``except`` covers every bad
    input) and a :class:`FileNotFoundError` (so generic IO handling still works).
    """

    def __init__(self, path: PathLike, problem: str = "no such file"):
        KittiFormatError.__init__(self, path, problem)
        self.filename = str(path)

    def __str__(self) -> str:  # OSError would otherwise format "[Errno None] ..."
        return self.args[0]


def read_text_file(path: PathLike, kind: str) -> str:
    """The text of a KITTI file of ``kind`` ("label", "calib", "split"), or the typed error."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise KittiFileNotFoundError(path) from None
    except IsADirectoryError:
        raise KittiFormatError(path, f"is a directory, expected a {kind} file") from None
    except UnicodeDecodeError:
        raise KittiFormatError(path, f"is not a text {kind} file") from None
