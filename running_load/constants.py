"""Constants shared by the core: physics, and the definitions of a reference contact and of a match."""

from typing import Final

#: Standard gravity (m/s^2), ISO 80000-3. Body weight is ``mass_kg * STANDARD_GRAVITY_MPS2``.
STANDARD_GRAVITY_MPS2: Final[float] = 9.80665

#: Contact threshold of a recorded vertical force (N): a foot is on the ground above it (the papers').
CONTACT_THRESHOLD_N: Final[float] = 20.0
#: Shortest reference contact kept (s).
MIN_REFERENCE_CONTACT_S: Final[float] = 0.08
#: Longest below-threshold gap merged into one reference contact (s): force-plate noise.
CONTACT_MERGE_GAP_S: Final[float] = 0.03
#: A detection matches a reference contact when their touch-downs are this close (s).
MATCH_TOLERANCE_S: Final[float] = 0.02
#: A single-plate reference contact longer than this is two contacts with no flight between (slow
#: running on one plate): it holds a second touch-down that the force cannot time (s).
MERGED_REFERENCE_CONTACT_S: Final[float] = 0.45
