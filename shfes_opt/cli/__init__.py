"""Command-line entry points (``main(argv=None) -> int``)."""
