"""The installed message class of a recorded type (imports the message packages)."""
from __future__ import annotations

import importlib

from .errors import UnknownMessageTypeError
from .msgdefs import normalize_type


def message_class(msgtype: str):
    """The installed Python class of ``pkg/msg/Type``; UnknownMessageTypeError if absent."""
    msgtype = normalize_type(msgtype)
    pkg, kind, name = msgtype.split("/")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise UnknownMessageTypeError(f"message type {msgtype} is not installed (no Python "
                                      f"module {pkg}.{kind} with {name})", msgtype) from None
