#!/usr/bin/env python
"""Generate one named dataset with a real simulator: ``make_dataset.py NAME --out DIR [--episodes N]``.

Run without arguments' ``--help`` for the list of names. Interrupted runs resume by default.
"""

import sys

from dmzoo.data.generate.registry import main

if __name__ == "__main__":
    sys.exit(main())
