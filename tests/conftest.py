"""Suite-wide test ordering."""

#: The longest test files (a minute or more each on two cores), run first: the suite runs on two
#: workers a file at a time (pytest.ini), in collection order, so a long file collected last
#: would leave one worker idle while the other finishes it.
SLOW_FIRST = ("test_readme.py", "test_pipeline.py", "test_generalisation.py",
              "test_cli_replicate.py", "test_replicate_coverage.py",
              "test_replicate_trust_dynamics.py", "test_mavlink.py", "test_mavlink_loop.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
