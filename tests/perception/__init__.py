"""Tests of torchpwlfd.perception (a package, so a conftest here would not shadow tests/conftest.py)."""
