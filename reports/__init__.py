"""pmbc.reports -- the study pipeline, TOML configuration, CLI, figures and HTML report.

The top floor: imports model, tuning and robustness; nothing imports it.
"""

from pmbc import __version__  # the installed distribution's (pyproject.toml), not a copy of it
