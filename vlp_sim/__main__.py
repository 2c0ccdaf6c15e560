"""``python -m vlp_sim``: the same as the ``vlp-sim`` command."""
import sys

from .cli import main

sys.exit(main())
