"""``python -m volskin_cli``: the command line."""

from ._launch import main

if __name__ == "__main__":  # a spawned worker imports this module as ``__mp_main__``: no bake
    main()
