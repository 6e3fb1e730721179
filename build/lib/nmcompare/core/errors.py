"""The one exception type for mistakes a user can fix (bad YAML, missing file, no LLVM).

The CLI prints its message as a single sentence and exits with status 2; anything else
that escapes is a bug in nmcompare and keeps its traceback.
"""


class UserError(Exception):
    """A problem in the input or environment, described in one sentence with its fix."""

    exit_code = 2


def cut(text, limit: int = 80) -> str:
    """A phrase from the input (a line, a token, an exception's text) cut to `limit`
    characters with an ellipsis, so a message stays one readable sentence whatever the
    input held (a 17 MB list, a 1 MB key)."""
    text = str(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def quote(value, limit: int = 80) -> str:
    """`repr(value)`, cut like `cut`."""
    return cut(repr(value), limit)
