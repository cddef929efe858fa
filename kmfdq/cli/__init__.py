"""The ``kmfdq`` command (``kmfdq.cli.main``) and what every command line shares (``kmfdq.cli.common``)."""
