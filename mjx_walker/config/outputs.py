"""Output folders: checked (creatable, writable, not a file) before anything is simulated."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from mjx_walker.config.walker_config import ConfigError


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


def atomic_write(path: str | Path, write) -> None:
    """``write(tmp_path)`` into a temporary file beside ``path``, then rename it over ``path``: a reader
    (or an interrupted run) never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def check_file_target(path: str | Path, option: str = "--out") -> Path:
    """A file to be written: its folder must be writable and the path must not be a directory."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {p}: is a directory, expected a file name")
    prepare_dir(p.parent if str(p.parent) else ".", option)
    return p
