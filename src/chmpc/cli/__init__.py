"""The ``chmpc`` command line, one module per command group.

* :mod:`chmpc.cli.main` -- the parser and the dispatch (``chmpc = chmpc.cli:main``);
* :mod:`chmpc.cli.args` -- argument types and output helpers shared by the groups;
* :mod:`chmpc.cli.simulate`, :mod:`~chmpc.cli.analyze`, :mod:`~chmpc.cli.compare`,
  :mod:`~chmpc.cli.reproduce`, :mod:`~chmpc.cli.studies` -- the command groups.

Nothing else in chmpc imports this package.
"""

from chmpc.cli.main import main

__all__ = ["main"]
