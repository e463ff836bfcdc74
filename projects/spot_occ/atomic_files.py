"""Files written so that a failure never leaves a half-written or clobbered one: the data
writers, the result JSONs of the tools and the checkpoints share this one rule."""
import json
import os
import os.path as osp
import tempfile
from typing import Callable


def atomic_write(path: str, write: Callable) -> None:
    """Write through ``write(file)`` into a temporary file, then rename it onto ``path``."""
    out_dir = osp.dirname(osp.abspath(path))
    os.makedirs(out_dir, exist_ok=True)
    fd, tmp_path = tempfile.mkstemp(dir=out_dir, prefix='.tmp_', suffix=osp.basename(path))
    try:
        with os.fdopen(fd, 'wb') as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())  # the bytes are on disk before the name points at them
        os.replace(tmp_path, path)
    except BaseException:
        if osp.exists(tmp_path):
            os.remove(tmp_path)
        raise


def write_json(path: str, content) -> None:
    """Write ``content`` as indented JSON, atomically: serialised first, then a temporary file
    renamed onto ``path``."""
    text = json.dumps(content, indent=2).encode()
    atomic_write(path, lambda file: file.write(text))
