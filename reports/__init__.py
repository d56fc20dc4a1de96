"""pmbc.reports -- the study pipeline, TOML configuration, CLI, figures and HTML report.

The top floor: imports model, tuning and robustness; nothing imports it.
"""

__version__ = "0.1.0"
