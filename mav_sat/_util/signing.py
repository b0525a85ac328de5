"""MAVLink 2 signing keys: one file format for the sitl, the controllers and the mission runner.

A key file holds the 32-byte secret either as exactly 32 raw bytes or as 64 hex digits (text,
surrounding whitespace ignored). Standard library only.
"""

from __future__ import annotations

from pathlib import Path

from mav_sat.errors import SigningKeyError


def load_signing_key(path: str) -> bytes:
    """Read a 32-byte signing key; ``SigningKeyError`` (a ``ValueError``) says what the file
    held instead."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read --signing-key {path}: {exc.strerror or exc}") from exc
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise SigningKeyError(f"--signing-key {path}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")
