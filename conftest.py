"""Repository-root conftest: puts the checkout on sys.path and keeps tests off the user's cache."""

import os
import tempfile

# Clips synthesised during tests go to a throw-away cache, never ~/.cache/navir.
os.environ["NAVIR_CACHE"] = tempfile.mkdtemp(prefix="navir-test-cache-")
