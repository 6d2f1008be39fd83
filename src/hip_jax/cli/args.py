"""Argument parsing shared by the commands (``run``, ``sweep``, ``evaluate``, ``plot``,
``latents``): an error names what is wrong and exits with code 2, before anything compiles.
Only ``argparse`` and ``sys``: a light command (``plot``) imports it without jax."""

from __future__ import annotations

import argparse
import sys


def fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def parse(p: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """``p.parse_args(argv)``, refusing an option given ``--`` as its value (``--seeds=--``):
    argparse drops the ``--`` (its end-of-options marker) from the value and hands on an empty
    list, which would reach the checks as a value of the wrong type or pass as unset."""
    args = p.parse_args(argv)
    for action in p._actions:
        if action.option_strings and getattr(args, action.dest, None) == [] and not action.nargs:
            fail(f"{action.option_strings[0]}='--' is invalid: '--' ends the options, it is not "
                 "a value")
    return args
