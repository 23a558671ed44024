"""Repository-root conftest: puts the checkout on sys.path so tests run against it."""
