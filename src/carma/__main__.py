"""``python -m carma`` is the ``carma`` command."""

from carma.cli.main import main

main()
