"""The ``youbot-hil`` command line: ``main`` builds the parser; one module per subcommand, each
with ``register(subparsers)``."""
