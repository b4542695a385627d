"""python -m rgiwm_launch: the same as the rgiwm_launch entry point."""

import sys

from rgiwm_launch.cli import main

sys.exit(main())
