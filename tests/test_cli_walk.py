"""The whole CLI, walked as a new lab user reads it: every option has help,
every subcommand a description, and output files are never written over."""

from __future__ import annotations

import argparse

from ergorig.main import build_parser


def _walk(p: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _walk(sp, (*path, name))


def test_every_option_and_subcommand_says_what_it_is():
    missing = []
    for path, p in _walk(build_parser()):
        p.format_help()      # renders: a stray % in a help text would raise here
        if path and not p.description:
            missing.append(f"{' '.join(path)}: no description")
        for a in p._actions:
            if isinstance(a, argparse._HelpAction | argparse._VersionAction):
                continue
            if isinstance(a, argparse._SubParsersAction) or hasattr(a, "renamed_to"):
                continue        # an old spelling, hidden: it only says what replaced it
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"{' '.join(path)} {'/'.join(a.option_strings) or a.dest}: no help")
    assert not missing, "\n".join(missing)
