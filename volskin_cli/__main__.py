"""``python -m volskin_cli``: the command line."""

from ._launch import main

if __name__ == "__main__":  # only when run as the program, not when imported
    main()
