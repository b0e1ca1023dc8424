"""``python -m grip``: the grip command line (grip.cli)."""

import sys

from grip.cli import main

sys.exit(main())
