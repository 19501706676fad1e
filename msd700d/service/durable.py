"""What makes a file's name survive a power cut: after creating or renaming a file, the
directory holding the name must be fsync'd too (the file's own fsync covers only its
data). Used by the raw-log writer and the learnt-state file."""

from __future__ import annotations

import os
from pathlib import Path


def fsync_dir(directory: str | os.PathLike[str]) -> None:
    """fsync the directory ``directory`` (OSError propagates)."""
    fd = os.open(Path(directory), os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
