"""A JSON file written so that a crash leaves the old or the new file whole, never a torn one."""

import json
import os
from pathlib import Path

from ecoflight_companion.errors import InputError


def write_json_atomic(path: Path, value: object) -> None:
    """Write `value` as JSON to `path` so that a crash leaves the old or the new file whole.

    Raises
    ------
    InputError
        If the file cannot be written (names the file and the reason).
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as file:
            json.dump(value, file, indent=1, sort_keys=True, allow_nan=False)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
        # The rename is durable only once the directory entry is on disk too.
        directory = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(directory)
        finally:
            os.close(directory)
    except OSError as error:
        raise InputError(f"cannot write {path}: {error.strerror}.") from None
