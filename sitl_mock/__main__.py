"""``python -m sitl_mock``: the same as the ``sitl-mock`` command."""

from sitl_mock.cli import main

raise SystemExit(main())
