"""``python -m imanip`` (and ``torchrun -m imanip``) is the ``imanip`` command."""

import sys

from .cli import main

sys.exit(main())
