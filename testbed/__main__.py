"""``python -m testbed``: the command-line interface."""

from testbed.cli import main

raise SystemExit(main())
