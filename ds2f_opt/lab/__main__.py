"""``python -m ds2f_opt.lab NAME [options]``: the same as ``ds2f-opt experiment NAME [options]``."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ds2f-opt experiment`` with ``argv`` (default ``sys.argv[1:]``); the exit code."""
    from ..cli import main as cli_main

    return cli_main(["experiment", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
