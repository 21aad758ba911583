"""Suite-wide test order.

The suite runs on two workers a file at a time (pytest.ini), in collection order. The README's
blocks (tests/test_readme.py, about 75 s, one test) are collected near the end, so one worker
ran them while the other had nothing left: they go first.
"""

FIRST = "test_readme.py"


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: item.path.name != FIRST)   # stable: the rest keep their order
