"""``python -m pmbc``: the ``pmbc`` command line (:func:`pmbc.reports.cli.main`)."""

import sys

from pmbc.reports.cli import main

sys.exit(main())
