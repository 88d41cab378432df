"""Command-line pieces the harnesses share."""

from __future__ import annotations

import argparse
import sys
import tomllib
from typing import Any


def scene_overrides(items: list[str], prog: str) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs as scene parameters; VALUE is read as in a grid file (TOML:
    ``0.8``, ``true``, ``"verlet"``), a bare word as a string. A pair without ``=`` stops the
    command with a message naming it (exit 2)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            print(f"{prog}: error: --set takes KEY=VALUE, got {item!r}", file=sys.stderr)
            raise SystemExit(2)
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[key] = value
    return out


def at_least(minimum: int, option: str, why: str = ""):
    """An argparse type: an integer no smaller than ``minimum``; the error names ``option``,
    the bound and, if given, ``why`` it is there."""
    def parse(text: str) -> int:
        value = int(text)
        if value < minimum:
            reason = f" ({why})" if why else ""
            raise argparse.ArgumentTypeError(
                f"{option} must be >= {minimum}{reason}, got {value}")
        return value
    return parse
