import atexit
import os
import shutil
import tempfile

import pytest

# the compiled-function cache of the tests is their own (a fresh folder per session), not the
# user's ~/.cache/fsmtune: the suite is hermetic and measures every compile it causes
if "FSMTUNE_CACHE_DIR" not in os.environ:
    os.environ["FSMTUNE_CACHE_DIR"] = tempfile.mkdtemp(prefix="fsmtune-test-cache-")
    atexit.register(shutil.rmtree, os.environ["FSMTUNE_CACHE_DIR"], True)

#: Long checks run in reduced size in CI; FSMTUNE_FULL=1 gives the full size.
FULL = os.environ.get("FSMTUNE_FULL", "") not in ("", "0")


@pytest.fixture
def full_size():
    return FULL
