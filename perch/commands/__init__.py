"""Subcommands of the ``perch`` command line (see :mod:`perch.cli`)."""
