"""The lab's tests: the shared recordings as in the package's tests (``test/shared_data.py``)."""

from shared_data import hamner, shared_alcantara2022, shared_trials  # noqa: F401 (fixtures)
