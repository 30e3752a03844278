"""The ``bbw-mj`` command line: the only package that parses arguments and prints.

One module per command family (:mod:`.testbed`, :mod:`.run`, :mod:`.geometry`),
the parser and the error handling in :mod:`.main`.  Nothing outside this
package imports it.
"""

from bbw_mj.cli.main import main

__all__ = ["main"]
