"""``python -m triplet_at ...``: the command line (``triplet-at``)."""
import sys

from triplet_at.app.cli import main

if __name__ == "__main__":
    sys.exit(main())
