import os

import pytest

#: Long checks run in reduced size in CI; FSMTUNE_FULL=1 gives the full size.
FULL = os.environ.get("FSMTUNE_FULL", "") not in ("", "0")


@pytest.fixture
def full_size():
    return FULL
