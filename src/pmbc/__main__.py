"""``python -m pmbc``: the ``pmbc`` command line (:func:`pmbc.reports.cli.entry`)."""

import sys

from pmbc.reports.cli import entry

sys.exit(entry())
