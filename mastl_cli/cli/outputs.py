"""Checks on output paths before long work starts, so a typo costs nothing."""

from __future__ import annotations

import os
from pathlib import Path

from mastl_cli.errors import InputFileError


def check_writable(path: Path) -> None:
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise InputFileError(f"cannot write {path}: it is a directory")
    if not folder.is_dir():
        raise InputFileError(f"cannot write {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise InputFileError(f"cannot write {path}: folder {folder} is not writable")
