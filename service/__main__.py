"""`gabortex-server` / `python -m service`: the HTTP service arrives with its own issue."""

import argparse


def main() -> None:
    parser = argparse.ArgumentParser(prog="gabortex-server")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.parse_args()
    print("gabortex-server: the HTTP service is not built yet (see the service issue).")


if __name__ == "__main__":
    main()
