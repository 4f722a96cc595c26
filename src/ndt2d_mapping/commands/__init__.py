"""Command-line tools; each module has a ``main(argv=None)`` that a script in
``scripts/`` calls."""
