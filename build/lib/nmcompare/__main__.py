"""`python -m nmcompare`: the command line."""

import sys

from nmcompare.cli import main

sys.exit(main())
