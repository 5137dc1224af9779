"""`python -m twsbgen`: the same command as the `twsbgen` console script."""

from .cli import main

if __name__ == "__main__":
    main()
