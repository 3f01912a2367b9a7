"""`python -m gabortex_client ...`: the `gabortex` command line."""

from ._cli import main

if __name__ == "__main__":
    raise SystemExit(main())
