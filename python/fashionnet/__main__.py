"""``python -m fashionnet`` runs the ``fashionnet`` command line."""

import sys

from fashionnet.cli import main

sys.exit(main())
