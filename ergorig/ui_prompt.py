"""A prompt on the terminal (stdin), for the interactive commands."""

from __future__ import annotations

import sys


def ask(prompt: str) -> str:
    sys.stdout.write(prompt)
    sys.stdout.flush()
    line = sys.stdin.readline()
    if not line:
        raise EOFError
    return line
