"""One module per ``ergorig`` subcommand; each has ``register(subparsers)``."""
