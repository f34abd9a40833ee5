"""``python -m bilinear_aod`` runs the ``bilinear-aod`` command."""

import sys

from bilinear_aod.cli import main

sys.exit(main())
