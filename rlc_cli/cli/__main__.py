"""`python -m rlc_cli.cli`: the `rlc` command."""

from .app import main

if __name__ == "__main__":
    main()
