"""``python -m kmfdq``: the ``kmfdq`` command (``kmfdq.cli.main``)."""

from kmfdq.cli.main import entry

if __name__ == "__main__":
    entry()
