"""pytest must not collect the mutation script (it edits sources in place)."""

collect_ignore_glob = ["*.py"]
