"""``python -m adaptive_slam`` runs the ``adaptive-slam`` command."""

import sys

from adaptive_slam.cli import main

sys.exit(main())
