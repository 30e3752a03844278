"""``python -m bbw_mj.cli``: the ``bbw-mj`` command line."""

import sys

from bbw_mj.cli.main import main

sys.exit(main())
