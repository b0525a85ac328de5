"""The checkout's upkeep, behind ``tools/``: docs/cli.md, the README's results table and the
results' .md files made again from the code, the fast tier's coverage check, the pictures of
docs/ and the flight-log samples of tests/data/. Each module is a ``main(argv)``."""
