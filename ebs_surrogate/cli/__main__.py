"""``python -m ebs_surrogate.cli``: the same as the ``ebs-surrogate`` command."""

import sys

from .main import main

sys.exit(main())
