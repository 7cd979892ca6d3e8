"""Files written whole or not at all: a temporary name beside the target, renamed over it on success.

A reader (a resumed run, training, another process) never sees a half-written export, summary, table or
checkpoint, and a stopped writer leaves the previous file intact. The temporary name carries the process
id (concurrent writers of one target never share it) and keeps the target's suffix (matplotlib and
others pick the format from it).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


@contextlib.contextmanager
def replacing(path):
    """Yields the temporary path to write; renames it over `path` when the block ends without error and
    removes it when it raises. Creates `path`'s folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def replacing_folder(path):
    """Yields a fresh temporary folder beside `path` to fill; when the block ends without error it takes
    `path`'s place whole (an existing `path` is moved aside first and removed after), and when it raises
    it is removed and `path` is left as it was. Creates `path`'s parent."""
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.{os.getpid()}.old")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_text_atomically(path, text: str) -> Path:
    with replacing(path) as tmp:
        tmp.write_text(text)
    return Path(path)
