"""`python -m dcur_ros.cli`: the `dcur` command."""

import sys

from dcur_ros.cli import main

sys.exit(main())
