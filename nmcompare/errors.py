"""The one exception type for mistakes a user can fix (bad YAML, missing file, no LLVM).

The CLI prints its message as a single sentence and exits with status 2; anything else
that escapes is a bug in nmcompare and keeps its traceback.
"""


class UserError(Exception):
    """A problem in the input or environment, described in one sentence with its fix."""

    exit_code = 2
