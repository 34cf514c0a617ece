"""`python -m mjx_hexa ...` runs the `mjx-hexa` command line."""

import sys

from mjx_hexa.app.cli import main

sys.exit(main())
