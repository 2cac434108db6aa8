"""synthesis package."""

import suspension_core  # noqa: F401  (first: the numerics pin, suspension_core.numerics, before numpy)
