"""rgiwm_bags tests: make the helper modules next to the tests (rosproc, synthbag) importable.

scripts/test.sh runs pytest with --import-mode=importlib, which does not put test directories
on sys.path.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
