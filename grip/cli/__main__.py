"""``python -m grip.cli`` (as ``python -m grip``; torchrun -m needs a module path)."""

import sys

from grip.cli import main

sys.exit(main())
