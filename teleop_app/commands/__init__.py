"""Subcommands of `dexgen`, one module each."""
