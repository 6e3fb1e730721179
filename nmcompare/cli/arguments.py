"""The command line's parser: every mistake in it is one sentence, every number bounded.

argparse answers a bad value with its usage block and a line such as "argument --spp:
invalid int value: '1.5'"; here `Parser.error` raises a `UserError` instead (one line,
exit 2, as every other bad input), and the typed options parse through `whole` and `real`,
whose refusals say what the flag takes.
"""

from __future__ import annotations

import argparse

from nmcompare.core.errors import UserError, cut

MAX_SEEDS = 256
"""`bench --seeds`: each seed is one more render of every sweep point."""
MAX_JOBS = 256
"""`validate --jobs`: worker processes at once."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are `UserError`s (subcommands get the same class)."""

    def error(self, message: str):
        text = message.strip()
        head, sep, rest = text.partition(": ")
        if sep and head.startswith("argument ") and rest.startswith("-"):
            raise UserError(rest)  # one of `whole`/`real`'s sentences, naming its flag
        raise UserError(
            f"{cut(text, 300)} (for {self.prog}); see {self.prog} --help.".replace("..", ".")
        )


def whole(flag: str, what: str, low: int, high, below: str = "out of range"):
    """A type for argparse: a whole number from `low` to `high` of `what` (`high` may be a
    function, asked only when the flag is given); `below` says what a smaller value is."""

    def parse(text: str) -> int:
        top = high() if callable(high) else high
        use = f"use a whole number of {what} from {low} to {top}"
        try:
            value = int(text.strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{flag} {cut(repr(text), 40)} is not a whole number; {use}."
            ) from None
        if not low <= value <= top:
            why = below if value < low else "out of range"
            raise argparse.ArgumentTypeError(f"{flag} {cut(value, 40)} is {why}; {use}.")
        return value

    return parse


def real(flag: str, what: str):
    """A type for argparse: a decimal number (`what`); its range is checked by the command,
    whose sentence says why (NaN and infinity parse, and are refused there)."""

    def parse(text: str) -> float:
        try:
            value = float(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{flag} {cut(repr(text), 40)} is not a number; use {what}."
            ) from None
        return value

    return parse
