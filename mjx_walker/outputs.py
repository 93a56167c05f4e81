"""Output folders: checked (creatable, writable, not a file) before anything is simulated."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .config import ConfigError


def prepare_dir(path: str | Path, option: str = "--out") -> Path:
    """Create ``path`` as a directory if needed and prove it writable; ConfigError otherwise."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {p}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"{option} {p}: cannot write there ({exc.strerror or exc})") from None
    return p


def check_file_target(path: str | Path, option: str = "--out") -> Path:
    """A file to be written: its folder must be writable and the path must not be a directory."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {p}: is a directory, expected a file name")
    prepare_dir(p.parent if str(p.parent) else ".", option)
    return p
