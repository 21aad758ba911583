"""Subcommands of ``trustseek``: one module each, imported here so they register themselves."""

from . import (
    demo,  # noqa: F401
    simulate,  # noqa: F401
    validate,  # noqa: F401
)
