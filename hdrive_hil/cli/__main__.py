"""``python -m hdrive_hil.cli``: the same as the ``hdrive-hil`` command."""

from hdrive_hil.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
