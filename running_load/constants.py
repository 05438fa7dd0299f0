"""Physical constants shared by the core."""

from typing import Final

#: Standard gravity (m/s^2), ISO 80000-3. Body weight is ``mass_kg * STANDARD_GRAVITY_MPS2``.
STANDARD_GRAVITY_MPS2: Final[float] = 9.80665
