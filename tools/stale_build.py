#!/usr/bin/env python3
"""Is the compiled code in the tree older than its C source? (an editable install)

    python tools/stale_build.py        # exit 1 and name them when any is stale

``pip install -e .`` compiles the C cores once; a ``git pull``, merge or checkout that
changes a ``.c`` or ``.h`` afterwards leaves the old ``.so`` in place, and Python imports
it without a word: the tests and ``tools/regen_golden.py`` would then measure the old
filter (it happened while merging two branches that both changed the core). The source
files' modification times say it: a checkout writes the files it changes.
"""

from __future__ import annotations

import importlib.machinery
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def stale_extensions(root: Path = ROOT) -> list[str]:
    """The built extension modules beside their sources that are older than any C
    source or header in their folder (a header is counted for every module beside it)."""
    out = []
    for src in sorted((root / "msd700d").rglob("_*.c")):
        sources = [src, *src.parent.glob("*.h")]
        newest = max(p.stat().st_mtime for p in sources)
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            built = src.with_name(src.stem + suffix)
            if built.exists() and built.stat().st_mtime < newest:
                out.append(str(built.relative_to(root)))
    return out


def main() -> int:
    stale = stale_extensions()
    for name in stale:
        print(f"stale build: {name} is older than its C source; run pip install -e .")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
