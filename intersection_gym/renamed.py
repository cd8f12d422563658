"""Old names of renamed classes, importable (with a ``DeprecationWarning``) until they go."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from typing import Any


def renamed_attributes(module: str, renamed: Mapping[str, str], namespace: Mapping[str, Any]) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` (PEP 562) that returns ``namespace[renamed[name]]`` for an old ``name``, with a
    ``DeprecationWarning`` naming the new one, and raises ``AttributeError`` for any other missing name.

    Use: ``__getattr__ = renamed_attributes(__name__, {"OldName": "NewName"}, globals())``.
    """
    def __getattr__(name: str) -> Any:
        if name in renamed:
            warnings.warn(f"{module}.{name} is deprecated; use {renamed[name]} (the same class)", DeprecationWarning,
                          stacklevel=2)
            return namespace[renamed[name]]
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
