"""Where the experiment runner reads and writes: packaged studies, checkout, cache, outputs."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

__all__ = [
    "PACKAGE_DIR",
    "STUDIES_DIR",
    "default_cache_dir",
    "default_out_dir",
    "display_path",
    "docs_dir",
    "git_commit",
    "source_checkout",
]

#: The ``ds2f_opt`` package directory (the estimator sources that key the caches live here).
PACKAGE_DIR = Path(__file__).resolve().parent.parent
#: The packaged study configs (``NAME.toml``).
STUDIES_DIR = Path(__file__).resolve().parent / "studies"


def source_checkout() -> Path | None:
    """The source checkout ``ds2f_opt`` is imported from, or None for an installed package."""
    root = PACKAGE_DIR.parent
    return root if (root / "pyproject.toml").is_file() else None


def default_cache_dir() -> Path:
    """``$DS2F_OPT_CACHE``, else ``.cache/`` of the source checkout, else ``~/.cache/ds2f_opt``."""
    env = os.environ.get("DS2F_OPT_CACHE")
    if env:
        return Path(env)
    root = source_checkout()
    if root is not None:
        return root / ".cache"
    return Path.home() / ".cache" / "ds2f_opt"


def default_out_dir(study: str) -> Path:
    """``./results/STUDY`` under the current directory."""
    return Path.cwd() / "results" / study


def docs_dir() -> Path:
    """``docs/`` of the source checkout.

    Raises
    ------
    ValueError
        If ``ds2f_opt`` is an installed package, not a source checkout.
    """
    root = source_checkout()
    if root is None:
        raise ValueError(
            f"--update-docs rewrites docs/ of a source checkout, but ds2f_opt is installed at "
            f"{PACKAGE_DIR}; give --out DIR instead"
        )
    return root / "docs"


def display_path(path: Path) -> str:
    """``path`` relative to the checkout (or, for packaged files, to the package's parent).

    Outputs name files this way, so that they hold no machine paths where it can be helped.
    """
    p = Path(path).resolve()
    for base in (source_checkout(), PACKAGE_DIR.parent):
        if base is not None and p.is_relative_to(base):
            return str(p.relative_to(base))
    return str(path)


def git_commit() -> str | None:
    """The checkout's ``HEAD`` commit (None outside a git checkout)."""
    root = source_checkout()
    if root is None:
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None
