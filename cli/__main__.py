"""``python -m ahrsref.cli``."""

import sys

from ahrsref.cli import main

sys.exit(main())
