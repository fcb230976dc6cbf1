"""`python -m stagejax` is `python -m stagejax.run`."""

import sys

from stagejax.run import main

sys.exit(main())
