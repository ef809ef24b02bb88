"""Subcommands of the ``motionfix`` CLI, one module each (see :mod:`motionfix.app.cli`)."""
