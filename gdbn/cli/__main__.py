"""``python -m gdbn.cli``: the same as the ``gdbn`` console script."""

from gdbn.cli import main

main()
