"""``python -m tdcr_nlp``: the ``tdcr-nlp`` command."""

import sys

from tdcr_nlp.entry import main

sys.exit(main())
