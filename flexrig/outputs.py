"""Output paths, checked before any work starts, and writes at the end that fail in one line.

A run that would fail only when it writes its results (a folder under a regular file, under
/proc, read-only, a log format python-can cannot write) is refused up front, naming the option;
a write that still fails at the end (the disk filled up meanwhile) is one line too."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import UsageError


def _why(e: OSError) -> str:
    where = f" ({e.filename})" if e.filename else ""
    return f"{e.strerror or e}{where}"


_made: list[list[Path]] = []  # the folders output_dir created for this command, deepest first


def output_dir(path: str | Path, option: str) -> Path:
    """Create the folder (and its parents) and prove a file can be written in it.  A command that
    then fails leaves none of the folders it created behind empty (command_outputs)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {p}: is a file, not a folder")
    new = [q for q in (p, *p.parents) if not q.exists()]
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as e:
        raise UsageError(f"{option} {p}: cannot write a folder there: {_why(e)}") from None
    finally:
        if new:
            _made.append(new)
    return p


@contextmanager
def command_outputs():
    """Around one command: if it fails (an error, an interrupt), the folders output_dir created for
    it that are still empty are removed; a folder with anything in it stays."""
    _made.clear()
    try:
        yield
    except BaseException:
        while _made:
            for q in _made.pop():
                try:
                    q.rmdir()  # (only an empty folder)
                except OSError:
                    break
        raise
    finally:
        _made.clear()


def output_file(path: str | Path, option: str) -> Path:
    """Prove the file can be created (or appended to) without changing it; its folder must exist."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {p}: is a folder; give a file name")
    existed = p.exists()
    try:
        with open(p, "a"):
            pass
    except OSError as e:
        raise UsageError(f"{option} {p}: cannot write this file: {_why(e)}") from None
    if not existed:
        p.unlink(missing_ok=True)
    return p


def log_file(path: str | Path, option: str = "--log") -> Path:
    """A CAN log path: writable, and of a format python-can writes (asked of python-can itself,
    by opening its logger for the same file name in a scratch folder)."""
    import can

    p = output_file(path, option)
    with tempfile.TemporaryDirectory() as scratch:
        try:
            can.Logger(os.path.join(scratch, p.name)).stop()
        except (ValueError, ImportError, NotImplementedError) as e:  # (NotImplementedError: a writer's optional package is missing)
            raise UsageError(f"{option} {p}: {e} (the file extension picks the format: .log is candump, .asc, .blf, .csv, ...)") from None
    return p


@contextmanager
def writing(path: str | Path, what: str):
    """Turn a failed write of `what` at `path` into one line."""
    try:
        yield
    except OSError as e:
        raise UsageError(f"cannot write {what} to {path}: {_why(e)}") from None
