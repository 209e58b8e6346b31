"""``python -m jaxfdi.cli``: the command line."""

import sys

from jaxfdi.cli.main import main

sys.exit(main())
