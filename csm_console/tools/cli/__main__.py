"""``python -m csm_console.tools.cli``: the ``csm-console`` command."""

import sys

from csm_console.tools.cli.parser import main

sys.exit(main())
