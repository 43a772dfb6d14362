"""``python -m dippest_jax.cli``: the ``dippest`` command."""

import sys

from dippest_jax.cli import main

sys.exit(main())
