"""Writing a file so that a crash, a full disk or a Ctrl-C never leaves half of it: the one way
checkpoints, ONNX exports and KM3D imports are written."""
from __future__ import annotations

import os
import tempfile
from typing import Callable, Union

PathLike = Union[str, "os.PathLike[str]"]


def write_atomic(path: PathLike, write: Union[bytes, Callable[[str], None]]) -> None:
    """Write ``path`` via a temporary file beside it, then rename: ``write`` is the bytes, or a function
    given the temporary path (e.g. ``lambda tmp: torch.save(payload, tmp)``). The file gets the usual
    umask-based mode; the temporary file is removed on any error."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    # A suffix matters: torch names the archive after the file stem, and ".rtm3d-x" has none.
    fd, tmp = tempfile.mkstemp(prefix=".rtm3d-", suffix=".tmp", dir=directory)
    os.close(fd)
    try:
        if isinstance(write, (bytes, bytearray, memoryview)):
            with open(tmp, "wb") as fh:
                fh.write(write)
        else:
            write(tmp)
        # mkstemp makes the file private (0600); a model file gets the usual mode.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
