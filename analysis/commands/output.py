"""Output folders that a command fills completely or not at all.

A command writes into a fresh staging folder and the files move into the output folder only once
the command has succeeded; a failure (or Ctrl-C) deletes the staging folder, so the output folder
never holds a half-written set of files.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def staged_folder(out: str | Path) -> Iterator[Path]:
    """Yield an empty staging folder whose files end up in ``out`` if the block succeeds.

    The staging folder is a hidden ``.trustseek-partial-*`` folder in the nearest existing
    folder of ``out`` (so the files are moved, not copied). On success ``out`` is created if
    missing and each staged file replaces any file of the same name in it; other files in
    ``out`` are left alone. On any exception nothing in or around ``out`` changes.

    Raises
    ------
    FileExistsError
        If a staged file would replace a folder in ``out`` (nothing is replaced then).
    """
    out = Path(out)
    home = next(p for p in (out.absolute(), *out.absolute().parents) if p.is_dir())
    staging = Path(tempfile.mkdtemp(prefix=".trustseek-partial-", dir=home))
    try:
        yield staging
        items = sorted(staging.iterdir())
        clashes = [str(out / item.name) for item in items if (out / item.name).is_dir()]
        if clashes:
            raise FileExistsError(f"cannot write over the folder(s) {clashes}")
        out.mkdir(parents=True, exist_ok=True)
        for item in items:
            shutil.move(item, out / item.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
