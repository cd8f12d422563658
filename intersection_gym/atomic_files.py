"""Files that are either complete or absent: every artifact is written to a temporary name and renamed.

A run killed mid-write leaves at most a hidden ``.<name>.*.tmp`` file (or a ``.partial`` folder) that no reader
trusts, never a truncated file under the real name.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def replacing(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; when the block ends without error, the file written there becomes
    ``path`` (readable by others, like a normally created file), else it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp makes files private (0600)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    with replacing(path) as tmp:
        tmp.write_text(text, newline="")
    return Path(path)


def write_json(path: str | os.PathLike[str], value: Any) -> Path:
    """:func:`write_text` of ``value`` as JSON (non-finite floats as ``null``, numpy scalars as Python ones)."""
    return write_text(path, json.dumps(json_safe(value), indent=1))


def save_figure(figure: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure atomically (the format comes from ``path``'s suffix)."""
    with replacing(path) as tmp:
        figure.savefig(tmp, **savefig_kwargs)
    return Path(path)


def replace_dir(source: Path, destination: Path) -> Path:
    """Move the finished folder ``source`` to ``destination``, replacing an older one (removed afterwards)."""
    if destination.exists():
        old = destination.with_name(f".{destination.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        destination.rename(old)
        source.rename(destination)
        shutil.rmtree(old, ignore_errors=True)
    else:
        source.rename(destination)
    return destination


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as ``None``, numpy scalars / arrays as Python values, tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value
