"""The ``humanoid-pose`` command."""

from __future__ import annotations

import argparse
import sys

from humanoid_pose import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="humanoid-pose",
        description="Teach a simulated humanoid what a posture word means.",
    )
    parser.add_argument("--version", action="version", version=f"humanoid-pose {__version__}")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
