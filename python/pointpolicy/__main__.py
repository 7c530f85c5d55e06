"""`python -m pointpolicy ...`: the `pointpolicy` console tool."""

import sys

from .cli import main

sys.exit(main())
