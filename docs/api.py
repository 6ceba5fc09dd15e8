"""Build the API reference (HTML, from the docstrings) with pdoc, warnings as errors.

    python docs/api.py -o docs/api        # then open docs/api/index.html

pdoc, not Sphinx: it reads the Google-style docstrings the code already has (``Args:``,
``Returns:``), needs no configuration tree or hand-written stubs, and builds the 60 modules in
seconds; a missing or broken reference shows up as a warning, which this script turns into a
failure (tests/test_api_docs.py runs it, so CI does).
"""
from __future__ import annotations

import argparse
import os
import pkgutil
import re
import sys
import warnings
from pathlib import Path

# pdoc resolves a NamedTuple's generated ``__init__`` annotations in the typing module's namespace,
# where the module's own names (np, jnp, ...) are unknown: a limitation of pdoc, not a broken
# reference.  The fields themselves are documented with their types.
_NAMEDTUPLE_INIT = re.compile(r"Error parsing type annotation .* for [\w.]+\.__init__\. Import of \w+ failed")


def module_specs() -> list[str]:
    """``beefilter`` and ``detection`` with every module of theirs.  ``beefilter.__all__`` names
    its public functions, which would hide its submodules from pdoc's walk, so each is named."""
    import pdoc.extract

    import beefilter

    base = ["beefilter", "detection"]
    walked = set(pdoc.extract.walk_specs(base))
    extra = [f"beefilter.{m.name}" for m in pkgutil.iter_modules(beefilter.__path__)
             if f"beefilter.{m.name}" not in walked]
    return base + sorted(extra)


def build(out: Path) -> list[str]:
    """Write the reference into ``out``; return the warnings that are errors (none on success)."""
    import pdoc

    os.environ.setdefault("PDOC_ALLOW_EXEC", "1")  # a dependency calls `uname -p` at import
    pdoc.render.configure(docformat="google", footer_text="beefilter API reference")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*module_specs(), output_directory=Path(out))
    return [str(w.message) for w in caught if not _NAMEDTUPLE_INIT.search(str(w.message))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/api"))
    errors = build(ap.parse_args().out)
    for e in errors:
        print("error:", e, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
