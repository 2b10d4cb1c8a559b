"""Command-line studies: `python -m studies.<name> --help`."""
