"""``python -m rbench.cli``: the ``rbench`` command."""
from rbench.cli import main

if __name__ == "__main__":  # pragma: no cover
    main()
