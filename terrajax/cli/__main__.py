"""`python -m terrajax.cli`."""

import sys

from . import main

sys.exit(main())
